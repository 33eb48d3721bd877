"""Figures (`dydex plot ...`): learning curves, the lambda_reg sweep, object paths, a frame strip.

dydex plot curves --runs runs/RUN_A runs/RUN_B --out docs/img/learning_curve.png
dydex plot sweep --ablation runs/ablate/ablation.json --out docs/img/lambda_sweep.png
dydex plot trajectories --checkpoint checkpoints/mappo_cpu_geometric --out docs/img/paths.png
dydex plot strip --checkpoint checkpoints/mappo_rgb --object cube --out docs/img/strip.png
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


def read_progress(run_dir: Path) -> dict[str, np.ndarray]:
    """Columns of a run's progress.csv as float arrays."""
    path = Path(run_dir) / "progress.csv"
    if not path.exists():
        raise FileNotFoundError(f"no progress.csv in {run_dir}")
    with path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} holds no iterations")
    return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]}


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over `window` iterations (NaNs ignored)."""
    if window <= 1:
        return y
    out = np.empty_like(y)
    for i in range(len(y)):
        chunk = y[max(0, i - window + 1) : i + 1]
        out[i] = np.nanmean(chunk) if np.isfinite(chunk).any() else np.nan
    return out


def chain(run_dirs: list[Path]) -> dict[str, np.ndarray]:
    """Logs of consecutive stages of one training (each warm-started from the last) as one log:
    samples, wall-clock and iterations continue from the previous stage's end."""
    logs = [read_progress(r) for r in run_dirs]
    keys = set.intersection(*(set(log) for log in logs))
    offsets = dict.fromkeys(("charts/samples", "charts/wall_clock_s", "iteration"), 0.0)
    out: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for log in logs:
        for k in keys:
            out[k].append(log[k] + offsets.get(k, 0.0))
        for k in offsets:
            offsets[k] = out[k][-1][-1]
    return {k: np.concatenate(v) for k, v in out.items()}


def plot_learning_curves(
    run_dirs: list[Path],
    out: Path,
    labels: list[str] | None = None,
    window: int = 20,
    chained: bool = False,
    metrics: tuple[str, ...] = ("charts/success_rate", "charts/hit_rate"),
) -> Path:
    """Success and hit rate (`metrics`) vs samples and vs wall-clock hours, one line per run (one
    line for consecutive warm-started stages with `chained`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    logs = [chain(run_dirs)] if chained else [read_progress(r) for r in run_dirs]
    names = [Path(r).name for r in run_dirs]
    names = [" + ".join(names)] if chained else names
    for i, log in enumerate(logs):
        label = labels[i] if labels else names[i]
        missing = [k for k in (*metrics, "charts/samples", "charts/wall_clock_s") if k not in log]
        if missing:
            raise ValueError(
                f"{names[i]}: progress.csv has no column(s) {missing} (not a `dydex train` run?)"
            )
        for key, style in zip(metrics, ("-", ":", "--"), strict=False):
            y = smooth(log[key], window)
            name = f"{label} {key.split('/')[-1].replace('_rate', '')}"
            axes[0].plot(log["charts/samples"] / 1e6, y, style, color=f"C{i % 10}", label=name)
            axes[1].plot(log["charts/wall_clock_s"] / 3600, y, style, color=f"C{i % 10}", label=name)
    axes[0].set_xlabel("samples (millions)")
    axes[1].set_xlabel("wall-clock (hours)")
    for ax in axes:
        ax.set_ylabel(f"rate (moving average, {window} iterations)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_lambda_sweep(sweep: dict[float, dict[str, float]], out: Path) -> Path:
    """Final hit and success rate vs lambda_reg, training and unseen objects (from `dydex ablate`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lams = sorted(sweep)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for key, style, label in (
        ("train_success_rate", "o-", "success, training objects"),
        ("unseen_success_rate", "s-", "success, unseen objects"),
        ("train_hit_rate", "o:", "hit, training objects"),
        ("unseen_hit_rate", "s:", "hit, unseen objects"),
    ):
        ax.plot(lams, [sweep[lam][key] for lam in lams], style, label=label)
    ax.set_xlabel("lambda_reg")
    ax.set_ylabel("rate after training")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_object_paths(outcomes: list, out: Path, title: str = "", objects: list[str] | None = None) -> Path:
    """Object paths per object, side view (x forward, z up) and top view (y left, x forward).

    Each `Outcome` needs `path` and `target` (`rollout(..., keep_paths=True)`). The whole episode
    is drawn; the cross is p_target, the colour
    says whether the episode was a success (green), a hit (orange) or neither (grey).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = objects or list(dict.fromkeys(o.object for o in outcomes))
    fig, axes = plt.subplots(2, len(names), figsize=(2.2 * len(names), 4.8), squeeze=False)
    for k, name in enumerate(names):
        side, top = axes[0, k], axes[1, k]
        for o in (o for o in outcomes if o.object == name):
            color = "tab:green" if o.success else ("tab:orange" if o.hit else "0.6")
            side.plot(o.path[:, 0], o.path[:, 2], color=color, lw=1)
            top.plot(o.path[:, 1], o.path[:, 0], color=color, lw=1)
            side.plot(o.target[0], o.target[2], "k+", ms=6)
            top.plot(o.target[1], o.target[0], "k+", ms=6)
        side.set_title(name, fontsize=9)
        side.set_xlabel("x (m)", fontsize=8)
        top.set_xlabel("y (m)", fontsize=8)
        if k == 0:
            side.set_ylabel("z (m)", fontsize=8)
            top.set_ylabel("x (m)", fontsize=8)
        for ax in (side, top):
            ax.set_aspect("equal", adjustable="datalim")
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    for top in axes[1]:
        top.invert_xaxis()  # y (the robot's left) to the left, as the robot sees it
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


@dataclass
class CurvesConfig:
    """Success (and hit) rate vs samples and wall-clock of training runs."""

    runs: list[Path] = field(default_factory=list)
    """Run directories (each with a progress.csv)."""
    labels: list[str] = field(default_factory=list)
    """A label per run (default: the directory names)."""
    out: Path = Path("docs/img/learning_curve.png")
    """Output PNG."""
    window: int = 20
    """Moving-average window, iterations."""
    chain: bool = False
    """The runs are consecutive warm-started stages of one training: one line."""
    success_only: bool = False
    """Plot the success rate only (the paper's ablation figure)."""

    def __post_init__(self) -> None:
        if not self.runs:
            raise ValueError("CurvesConfig.runs: give at least one run directory")
        if self.labels and len(self.labels) != (1 if self.chain else len(self.runs)):
            raise ValueError("CurvesConfig.labels: one label per run (one in all with --chain)")
        if self.window < 1:
            raise ValueError(f"CurvesConfig.window must be >= 1, got {self.window}")


@dataclass
class SweepConfig:
    """Hit and success rate vs lambda_reg from a `dydex ablate` table."""

    ablation: Path = Path("runs/ablate/ablation.json")
    """The ablation.json `dydex ablate` wrote."""
    out: Path = Path("docs/img/lambda_sweep.png")
    """Output PNG."""


@dataclass
class TrajectoriesConfig:
    """Object paths per object of a policy pair's evaluation episodes."""

    checkpoint: Path = Path("checkpoints/mappo_cpu_geometric")
    """Run directory of the policy pair."""
    objects: str = "train"
    """Objects to throw."""
    episodes: int = 4
    """Episodes per object."""
    seed: int = 0
    """Seed of the env."""
    out: Path = Path("docs/img/object_paths.png")
    """Output PNG."""


@dataclass
class StripConfig:
    """A two-view (external | head camera) frame strip of one handover."""

    checkpoint: Path = Path("checkpoints/mappo_rgb")
    """Run directory of the policy pair."""
    object: str = "cube"
    """The thrown object."""
    seed: int = 0
    """Seed of the env."""
    frames: int = 6
    """Frames in the strip, evenly spread over the episode."""
    out: Path = Path("docs/img/handover_strip.png")
    """Output PNG."""


def curves(cfg: CurvesConfig) -> Path:
    metrics = ("charts/success_rate",) if cfg.success_only else ("charts/success_rate", "charts/hit_rate")
    return plot_learning_curves(cfg.runs, cfg.out, cfg.labels or None, cfg.window, cfg.chain, metrics)


def variant_lambda(name: str) -> float | None:
    """lambda_reg of a `dydex ablate` run by its variant name, None for runs outside the sweep."""
    if name == "ours":
        return 0.2
    if name == "no_human_reg":
        return 0.0
    if name.startswith("lambda_"):
        return float(name.removeprefix("lambda_"))
    return None


def sweep(cfg: SweepConfig) -> Path:
    data = json.loads(Path(cfg.ablation).read_text())
    table = data["table"]
    points = {}
    for name, row in table.items():
        lam = variant_lambda(name)
        if lam is not None:
            points[lam] = row
    if len(points) < 2:
        raise ValueError(f"{cfg.ablation}: the sweep needs runs at two lambda_reg values at least")
    return plot_lambda_sweep(points, cfg.out)


def _policy_rollout(checkpoint: Path, objects: str, episodes: int, seed: int, **kw):
    """`episodes` deterministic episodes per object of a checkpoint's policy pair (one env each);
    the env's object names and the `Rollouts` (`kw` goes to `rollout`)."""
    from dydex.eval.evaluate import EvalConfig, policy_rollout

    cfg = EvalConfig(
        checkpoint=checkpoint, objects=objects, episodes=episodes, envs_per_object=episodes, seed=seed
    )
    return policy_rollout(cfg, **kw)


def trajectories(cfg: TrajectoriesConfig) -> Path:
    names, result = _policy_rollout(cfg.checkpoint, cfg.objects, cfg.episodes, cfg.seed, keep_paths=True)
    return plot_object_paths(
        result.outcomes, cfg.out, title=f"{cfg.checkpoint} (seed {cfg.seed})", objects=names
    )


def frame_strip(cfg: StripConfig) -> Path:
    import imageio.v2 as imageio

    from dydex.eval.video import strip

    _, result = _policy_rollout(cfg.checkpoint, cfg.object, 1, cfg.seed, film=[0])
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(out, strip(result.frames[0], cfg.frames))
    return out
