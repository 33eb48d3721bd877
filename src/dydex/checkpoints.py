"""Checkpoint files: finding the committed ones from any directory, reading any one with a clear error.

The committed policies live in the repository's `checkpoints/` folder and the defaults of the
commands name them relatively (`checkpoints/mappo_rgb`). The package is installed editable from
that repository (`src/dydex`), so a relative path that does not exist from the working directory
is looked up in the repository too: `cd /tmp && dydex demo` finds `checkpoints/mappo_rgb`.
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
        return torch.load(path, weights_only=weights_only, **kw)
    except Exception as exc:  # pickle, zip and EOF errors for damaged files; torch has no common type
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(
            f"{what} {path} is not a readable torch checkpoint (truncated, or not written by dydex): {reason}"
        ) from exc


def require_keys(blob: Any, keys: tuple[str, ...], path: str | Path, what: str = "checkpoint") -> None:
    """Raise CheckpointError unless `blob` is a dict holding every one of `keys`."""
    missing = [k for k in keys if not isinstance(blob, dict) or k not in blob]
    if missing:
        raise CheckpointError(f"{what} {path} lacks {missing}: it was not written by this command")
