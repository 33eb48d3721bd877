"""The trajectories figure: hand and object paths of several throws per thrower (cf. the paper's
Fig. "trajectories"), drawn with matplotlib (Agg, no display needed).

Two views per thrower, both world frame in metres: seen from the front (y across, z up: the arc)
and from above (y across, x forward). Solid: the object's centre until the catcher first touches
it; dotted: the thrower's palm; crosses: each throw's p_target.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dydex.demos.episodes import Episode


def _select(episodes: list[Episode], count: int) -> list[Episode]:
    """Up to `count` episodes, one per object first, in their order."""
    chosen, seen = [], set()
    for e in episodes:
        if e.object not in seen:
            chosen.append(e)
            seen.add(e.object)
    for e in episodes:
        if len(chosen) >= count:
            break
        if e not in chosen:
            chosen.append(e)
    return chosen[:count]


def plot_trajectories(results: dict[str, list[Episode]], out: str | Path, per_thrower: int = 6) -> Path:
    """Write the figure of `results` (thrower name -> its episodes) to `out` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    names = list(results)
    fig, axes = plt.subplots(2, len(names), figsize=(4.6 * len(names), 7.6), squeeze=False)
    colors = plt.get_cmap("tab10")
    for col, name in enumerate(names):
        front, top = axes[0, col], axes[1, col]
        for k, e in enumerate(_select(results[name], per_thrower)):
            c = colors(k % 10)
            hits = np.flatnonzero(e.hit)
            end = int(hits[0]) + 1 if hits.size else len(e.p_obj)
            obj, hand = e.p_obj[:end], e.p_hand[:end]
            label = f"{e.object} ({100 * e.extras.get('closest', np.nan):.1f} cm)"
            front.plot(obj[:, 1], obj[:, 2], "-", color=c, lw=1.6, label=label)
            front.plot(hand[:, 1], hand[:, 2], ":", color=c, lw=1.2)
            top.plot(obj[:, 1], obj[:, 0], "-", color=c, lw=1.6)
            top.plot(hand[:, 1], hand[:, 0], ":", color=c, lw=1.2)
            front.plot(e.target[1], e.target[2], "x", color=c, ms=8, mew=2)
            top.plot(e.target[1], e.target[0], "x", color=c, ms=8, mew=2)
        front.set_title(f"{name}: seen from the front (solid object, dotted palm)")
        front.set_xlabel("y (m, robot's left)")
        front.set_ylabel("z (m)")
        front.legend(fontsize=7, loc="lower center")
        top.set_title(f"{name}: from above")
        top.set_xlabel("y (m, robot's left)")
        top.set_ylabel("x (m, forward)")
        for ax in (front, top):
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
