"""When a pair's thrower lets go, per object, and how the catch fares by release time.

A learned thrower has no clock: it decides from its observation when the back-swing ends and the
forward swing starts, so its release time can depend on the object it sees. This script runs
`dydex eval`'s rollout (its env, objects, seeds and episode budgets) with a checkpoint's pair and
reads each episode's release (`Outcome.release`: the step after the last one at which the
thrower's hand touches the object before the catcher's first touch, the release of the eval's
human-likeness figures); an episode whose thrower still holds the object at its last step with no
catch is "not released". Per object it prints the median and 90th percentile release time (s from
the episode's start), the share not released, and the success rate of the released episodes in
each bin of release time (`--bins`, s).

    python benchmarks/release_time.py --checkpoint checkpoints/mappo_cpu_geometric \
        --objects cube,cuboid_b,bottle,sugar_box --episodes 48 --seed 0
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def summarise(episodes: list[tuple[int | None, bool]], dt: float, bins: list[float]) -> dict:
    """Per object: its episodes' (release step or None, success) as the printed figures."""
    released = np.array([r for r, _ in episodes if r is not None], dtype=float) * dt
    ok = np.array([s for r, s in episodes if r is not None], dtype=bool)
    which = np.digitize(released, bins)  # bin k: bins[k - 1] <= t < bins[k]
    per_bin = []
    for k in range(len(bins) + 1):
        mask = which == k
        rate = float(ok[mask].mean()) if mask.any() else None
        per_bin.append({"episodes": int(mask.sum()), "success": rate})
    return {
        "episodes": len(episodes),
        "median_s": float(np.median(released)) if released.size else None,
        "p90_s": float(np.percentile(released, 90)) if released.size else None,
        "not_released": sum(r is None for r, _ in episodes) / len(episodes),
        "bins": per_bin,
        "success": float(np.mean([s for _, s in episodes])),
    }


def run(args) -> dict:
    from dydex.eval.evaluate import EvalConfig, policy_rollout

    cfg = EvalConfig(
        checkpoint=args.checkpoint,
        objects=args.objects,
        episodes=args.episodes,
        envs_per_object=args.envs_per_object,
        seed=args.seed,
        human_policy=None,
    )
    _, result = policy_rollout(cfg)
    episodes: dict[str, list[tuple[int | None, bool]]] = {}
    for o in result.outcomes:
        episodes.setdefault(o.object, []).append((o.release, o.success))
    return {name: summarise(eps, result.step_dt, args.bins) for name, eps in episodes.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=Path("checkpoints/mappo_cpu_geometric"))
    ap.add_argument("--objects", default="train")
    ap.add_argument("--episodes", type=int, default=48, help="episodes per object")
    ap.add_argument("--envs-per-object", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bins", type=float, nargs="+", default=[1.2, 1.8], help="release-time bin edges (s)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.episodes < 1 or args.envs_per_object < 1:
        ap.error(
            f"--episodes and --envs-per-object must be >= 1, got {args.episodes}, {args.envs_per_object}"
        )
    if any(b <= 0 for b in args.bins) or sorted(args.bins) != args.bins:
        ap.error(f"--bins must be increasing times > 0 s, got {args.bins}")
    out = run(args)
    edges = [0.0, *args.bins, float("inf")]
    labels = [f"{lo:g}-{hi:g} s" for lo, hi in zip(edges[:-2], edges[1:-1], strict=True)]
    labels.append(f"> {edges[-2]:g} s")
    head = "| object | episodes | release median / p90 (s) | not released | "
    print(head + " | ".join(labels) + " | success |")
    print("|---|---|---|---|" + "---|" * len(labels) + "---|")
    pct = lambda x: "-" if x is None else f"{100 * x:.1f} %"  # noqa: E731
    sec = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
    for name, r in out.items():
        cells = [f"{pct(b['success'])} of {b['episodes']}" for b in r["bins"]]
        release = f"{sec(r['median_s'])} / {sec(r['p90_s'])}"
        row = f"| {name} | {r['episodes']} | {release} | {pct(r['not_released'])} | "
        print(row + " | ".join(cells) + f" | {pct(r['success'])} |")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        config = {k: str(v) for k, v in vars(args).items()}
        args.json.write_text(json.dumps({"config": config, "objects": out}, indent=1))


if __name__ == "__main__":
    main()
