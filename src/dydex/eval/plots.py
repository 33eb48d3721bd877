"""Figures from training logs (`progress.csv` of run directories).

python -m dydex.eval.plots runs/RUN_A runs/RUN_B --out docs/img/learning_curve.png
"""

from __future__ import annotations

import argparse
import csv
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
    run_dirs: list[Path], out: Path, labels: list[str] | None = None, window: int = 20, chained: bool = False
) -> Path:
    """Success and hit rate vs samples and vs wall-clock hours, one line per run (one line for
    consecutive warm-started stages with `chained`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    logs = [chain(run_dirs)] if chained else [read_progress(r) for r in run_dirs]
    names = [Path(r).name for r in run_dirs]
    names = [" + ".join(names)] if chained else names
    for i, log in enumerate(logs):
        label = labels[i] if labels else names[i]
        for key, style in (("charts/success_rate", "-"), ("charts/hit_rate", ":")):
            y = smooth(log[key], window)
            name = f"{label} {key.split('/')[-1].replace('_rate', '')}"
            axes[0].plot(log["charts/samples"] / 1e6, y, style, label=name)
            axes[1].plot(log["charts/wall_clock_s"] / 3600, y, style, label=name)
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


def main() -> None:
    parser = argparse.ArgumentParser(description="Plot learning curves of dydex runs.")
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=Path("docs/img/learning_curve.png"))
    parser.add_argument("--labels", nargs="*", default=None)
    parser.add_argument("--window", type=int, default=20)
    parser.add_argument("--chain", action="store_true", help="the runs are consecutive warm-started stages")
    args = parser.parse_args()
    print(plot_learning_curves(args.runs, args.out, args.labels, args.window, args.chain))


if __name__ == "__main__":
    main()
