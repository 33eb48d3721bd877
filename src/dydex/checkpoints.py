"""Checkpoint files: finding the committed ones from any directory, reading any one with a clear error.

The committed policies live in the repository's `checkpoints/` folder and the defaults of the
commands name them relatively (`checkpoints/mappo_rgb`). The package is installed editable from
that repository (`src/dydex`), so a relative path that does not exist from the working directory
is looked up in the repository too: `cd /tmp && dydex demo` finds `checkpoints/mappo_rgb`.

A block-diagonal weight (`dydex merge`'s inner layers) is written as its diagonal blocks, under
`<name>.weight_blocks` (`pack_blocks`), and `load` restores the dense `<name>.weight`
(`expand_blocks`): readers see the dense tensor, the file holds 1/K of it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]
"""The repository the package is installed from (the folder holding `src/dydex`)."""


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read; the message names the file and the cause."""


def candidates(path: str | Path) -> list[Path]:
    """Where `path` is looked for, in order: as given, then (relative paths only) in the repository."""
    path = Path(path).expanduser()
    places = [path]
    if not path.is_absolute() and (REPO_ROOT / path).resolve() != path.resolve():
        places.append(REPO_ROOT / path)
    return places


def locate(path: str | Path, what: str = "checkpoint") -> Path:
    """The first of `candidates(path)` that exists. Raises FileNotFoundError naming every place looked."""
    places = candidates(path)
    for place in places:
        if place.exists():
            return place
    looked = " and ".join(str(p.resolve()) for p in places)
    raise FileNotFoundError(f"{what}: nothing at {path} (looked in {looked})")


def load(path: str | Path, what: str = "checkpoint", weights_only: bool = False, **kw: Any) -> Any:
    """`torch.load(path)`, with a truncated, empty or foreign file raising CheckpointError that names
    the file and what was wrong (torch's own message names neither: "invalid load key, '\\x9c'")."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what}: no file at {path}")
    try:
        blob = torch.load(path, weights_only=weights_only, **kw)
    except Exception as exc:  # pickle, zip and EOF errors for damaged files; torch has no common type
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(
            f"{what} {path} is not a readable torch checkpoint (truncated, or not written by dydex): {reason}"
        ) from exc
    return expand_blocks(blob)


BLOCKS = ".weight_blocks"
"""The suffix of a block-diagonal weight written as its blocks (`pack_blocks`)."""


def diagonal_blocks(w: Any, k: int) -> Any:
    """The `k` equal diagonal blocks of the matrix `w`, shape (k, rows/k, cols/k), where everything
    off them is exactly zero; None where it is not block-diagonal so."""
    import torch

    rows, cols = w.shape
    if k < 1 or rows % k or cols % k:
        return None
    r, c = rows // k, cols // k
    blocks = torch.stack([w[i * r : (i + 1) * r, i * c : (i + 1) * c] for i in range(k)])
    return blocks if torch.equal(torch.block_diag(*blocks), w) else None


def pack_blocks(state: dict, names: list[str], k: int) -> dict:
    """`state` with each `<name>.weight` of `names` that is block-diagonal in `k` equal blocks
    (`diagonal_blocks`) written as `<name>.weight_blocks`, shape (k, out/k, in/k); a weight that
    is not stays as it is."""
    packed = {}
    for name in names:
        blocks = diagonal_blocks(state[f"{name}.weight"], k)
        if blocks is not None:
            packed[f"{name}.weight"] = blocks.clone()
    # The keys keep their order, as a state dict's do.
    return {
        (f"{key[: -len('.weight')]}{BLOCKS}" if key in packed else key): packed.get(key, v)
        for key, v in state.items()
    }


def expand_blocks(blob: Any) -> Any:
    """`blob` with every `<name>.weight_blocks` in its dicts (at any depth) replaced by the dense
    block-diagonal `<name>.weight` (`pack_blocks`); a dict without any is returned as it is."""
    if not isinstance(blob, dict):
        return blob
    import torch

    out, changed = {}, False
    for key, value in blob.items():
        if isinstance(key, str) and key.endswith(BLOCKS) and isinstance(value, torch.Tensor):
            out[key[: -len(BLOCKS)] + ".weight"] = torch.block_diag(*value)
            changed = True
        else:
            out[key] = expand_blocks(value)
            changed = changed or out[key] is not value
    return out if changed else blob


def require_keys(blob: Any, keys: tuple[str, ...], path: str | Path, what: str = "checkpoint") -> None:
    """Raise CheckpointError unless `blob` is a dict holding every one of `keys`."""
    missing = [k for k in keys if not isinstance(blob, dict) or k not in blob]
    if missing:
        raise CheckpointError(f"{what} {path} lacks {missing}: it was not written by this command")
