"""What a pair's unsuccessful episodes are, by kind, per object.

`dydex eval` counts the failures that end an episode; an episode can also run to its time-out with
no failure and still not succeed (the catcher's hand not alone on the object at the last step).
This script runs `dydex eval`'s rollout (its env, seeds and episode budgets) and sorts each
unsuccessful episode by its failures (or "none"), whether the catcher ever touched the object
("hit" / "no hit"), and where the object ended: within `--near` m of p_target ("at the target"),
within 0.1 m of where it started ("where it started") or elsewhere, and whether it was falling
at the last step (moving down faster than `FALLING`: a drop the failure caught before the floor).

    python benchmarks/miss_kinds.py --checkpoint checkpoints/mappo_cpu_geometric --objects sugar_box \
        --episodes 48 --seed 0
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

FALLING = 0.5
"""Downward speed (m/s) over the last step above which the object counts as falling."""


def kind(outcome, near: float, step_dt: float) -> str:
    """One unsuccessful episode's kind: failures, hit, where the object ended, falling or not."""
    end, start = outcome.path[-1], outcome.path[0]
    falling = (outcome.path[-2][2] - end[2]) / step_dt > FALLING
    if np.linalg.norm(end - outcome.target) < near:
        where = "at the target"
    elif np.linalg.norm(end - start) < 0.1:
        where = "where it started"
    else:
        where = "elsewhere"
    failures = ",".join(outcome.failures) or "none"
    hit = "hit" if outcome.hit else "no hit"
    return f"{failures} / {hit} / {where} / {'falling' if falling else 'not falling'}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=Path("checkpoints/mappo_cpu_geometric"))
    ap.add_argument("--objects", default="sugar_box")
    ap.add_argument("--episodes", type=int, default=48, help="episodes per object")
    ap.add_argument("--envs-per-object", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--near", type=float, default=0.15, help="metres from p_target")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.near <= 0:
        ap.error(f"--near must be > 0 m, got {args.near}")

    from dydex.eval.evaluate import EvalConfig, policy_rollout

    cfg = EvalConfig(
        checkpoint=args.checkpoint,
        objects=args.objects,
        episodes=args.episodes,
        envs_per_object=args.envs_per_object,
        seed=args.seed,
        human_policy=None,
    )
    _, result = policy_rollout(cfg, keep_paths=True)
    table: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for o in result.outcomes:
        table[o.object]["success" if o.success else kind(o, args.near, result.step_dt)] += 1
    out = {name: dict(counts.most_common()) for name, counts in table.items()}
    for name, counts in out.items():
        print(f"{name}: {sum(counts.values())} episodes")
        for k, n in counts.items():
            print(f"  {n:4d}  {k}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"config": {k: str(v) for k, v in vars(args).items()}, "kinds": out}))


if __name__ == "__main__":
    main()
