"""`dydex scale`: a checkpoint whose agent's arm commands are scaled about a mean.

    dydex scale --checkpoint runs/merged --about runs/pass2 --scale 0.9 --out runs/scaled

A student fit by MSE on observations that do not determine its teacher's commands shrinks them
toward their mean (`benchmarks/label_fit.py` measures the gain, the least-squares slope of its
commands on the labels), and what the observation noise puts into its commands rides on the
same gain. `scale` writes a copy of a checkpoint whose agent's arm commands (the arm part of its
action, `EnvConfig`'s velocity commands) are out' = m + s (out - m): the actor's last layer
rewritten (W' = s W and b' = s b + (1 - s) m on the arm's rows), every other weight, the hand's
rows and the other agent kept, so the copy is the same network and `dydex eval`, `export`,
`deploy`, `merge` and `distill --teacher` read it as any other. m is the mean of the arm labels
of a distillation's dataset (`about`: the run directory of a `dydex experts distill` or its
`dataset.npz`), or 0. The copy's config.json records what was done under `scale`. Measured
(docs/results.md, study 25): the RGB catcher's arm commands at 0.9 hand over 1,270 of 1,296 over
seeds 11-13 against 1,254 for the same network at 1; at 1.1 and 1.25, fewer.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dydex.envs.handover import AGENTS
from dydex.policies.ensemble import _linear_keys
from dydex.runs import atomic_save
from dydex.serialize import write_json

__all__ = ["ScaleConfig", "scale", "scale_arm"]


@dataclass
class ScaleConfig:
    """Scale a checkpoint's arm commands about a mean (module doc)."""

    checkpoint: Path = Path("checkpoints/mappo_rgb")
    """The checkpoint (`checkpoint.pt` or its run directory)."""
    out: Path = Path("runs/scaled")
    """Output run directory: checkpoint.pt and config.json."""
    scale: float = 0.9
    """s in out' = m + s (out - m); in (0, 2]."""
    about: Path | None = None
    """A distillation's run directory or `dataset.npz`: m is the mean of its arm labels of `agent`
    (None: m = 0)."""
    agent: str = "catcher"
    """The agent whose arm commands are scaled."""

    def __post_init__(self) -> None:
        if not 0.0 < self.scale <= 2.0:
            raise ValueError(f"ScaleConfig.scale must be in (0, 2], got {self.scale}")
        if self.agent not in AGENTS:
            raise ValueError(f"ScaleConfig.agent must be one of {AGENTS}, got {self.agent!r}")
        if self.about is not None and not _dataset(Path(self.about)).is_file():
            raise ValueError(f"ScaleConfig.about: no dataset.npz at {self.about}")


def _dataset(path: Path) -> Path:
    return path / "dataset.npz" if path.is_dir() else path


def scale_arm(state: dict, arm: slice, scale: float, mean: torch.Tensor) -> dict:
    """A copy of an agent's state dict whose actor's `arm` outputs are `mean + scale (out - mean)`."""
    state = dict(state)
    name = _linear_keys(state, "actor.net")[-1]  # a merge's packed inner layers are not listed: no matter
    w, b = state[f"{name}.weight"].clone(), state[f"{name}.bias"].clone()
    w[arm] *= scale
    b[arm] = scale * b[arm] + (1.0 - scale) * mean.to(b.dtype)
    state[f"{name}.weight"], state[f"{name}.bias"] = w, b
    return state


def scale(cfg: ScaleConfig) -> Path:
    """Write the scaled copy of `cfg.checkpoint`; return its run directory."""
    from dydex.checkpoints import require_keys
    from dydex.envs.layout import layout_for
    from dydex.eval.evaluate import checkpoint_file, run_config, run_env_config

    file = checkpoint_file(Path(cfg.checkpoint))
    if not file.is_file():
        raise ValueError(f"ScaleConfig.checkpoint: no such checkpoint {file}")
    arm = layout_for(run_env_config(file)).action[cfg.agent]["arm"]
    mean = torch.zeros(arm.stop - arm.start)
    if cfg.about is not None:
        labels = np.load(_dataset(Path(cfg.about)))[f"{cfg.agent}_label"]
        mean = torch.as_tensor(labels[:, arm].mean(0))
    # Loaded as written: a merge's inner layers stay packed (its output layer never is).
    blob = torch.load(file, map_location="cpu", weights_only=False)
    require_keys(blob, ("agents",), file)
    blob["agents"][cfg.agent] = scale_arm(blob["agents"][cfg.agent], arm, cfg.scale, mean)
    config = run_config(file)
    config["scale"] = {
        "checkpoint": str(file),
        "agent": cfg.agent,
        "scale": cfg.scale,
        "about": None if cfg.about is None else str(_dataset(Path(cfg.about))),
        "mean": mean.tolist(),
    }
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_save(blob, out / "checkpoint.pt")
    write_json(out / "config.json", config)
    print(json.dumps({"out": str(out), "agent": cfg.agent, "scale": cfg.scale}))
    return out
