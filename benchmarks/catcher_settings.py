"""The privileged catcher under other settings, beside a checkpoint's thrower or the privileged one.

`dydex experts mix` runs the experts with their defaults; this script rolls the same mixed pair out
(the checkpoint's env and arm filter, randomisation on) with the privileged catcher's
`ScriptedCatcherConfig` changed by `--set name=value ...` (one variant per value; "base" is the
defaults), and counts success and the failures that end the episodes. With `--contacts` it also
counts, over the episodes ended by `unintended_contact`, the contacts at their last step that do
not involve the object (geom pairs): which body the arm touched. The numbers in docs/results.md
(study 17) come from:

    python benchmarks/catcher_settings.py --objects train --episodes 432 --num-envs 36 --seed 14 \
        --set base brake_time=0.2 brake_time=0.1 brake_travel=0.2 brake_travel=0.4 \
        give=0.45,0.45,0.4 give=0.65,0.65,0.6 close_lead=0.03
    python benchmarks/catcher_settings.py --objects sugar_box --episodes 96 --num-envs 24 --seed 14 --set ...
    python benchmarks/catcher_settings.py --thrower expert --objects sphere,cuboid_b --episodes 192 \
        --num-envs 24 --seed 14 --contacts
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
from pathlib import Path

import numpy as np


def parse_setting(text: str) -> tuple[str, dict]:
    """ "name=value" (a float, or comma-separated floats for a tuple) as (label, changes); "base": none."""
    from dydex.experts.catcher import ScriptedCatcherConfig

    if text == "base":
        return text, {}
    name, sep, value = text.partition("=")
    fields = {f.name: f.default for f in dataclasses.fields(ScriptedCatcherConfig)}
    if not sep or name not in fields:
        raise SystemExit(f"--set: expected NAME=VALUE with NAME one of {sorted(fields)}, got {text!r}")
    try:
        parts = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise SystemExit(
            f"--set {name}: expected a number, or numbers joined by commas, got {value!r}"
        ) from None
    if isinstance(fields[name], int) and len(parts) == 1:
        if not parts[0].is_integer():
            raise SystemExit(f"--set {name}: expected a whole number, got {value!r}")
        return text, {name: int(parts[0])}
    return text, {name: parts if len(parts) > 1 else parts[0]}


def rollout(args: argparse.Namespace, changes: dict) -> dict:
    """`dydex experts mix`'s rollout with the privileged catcher's settings changed; with
    `--contacts`, the arm's contacts that ended `unintended_contact` episodes, counted."""
    from dydex.experts.catcher import ScriptedCatcherConfig
    from dydex.experts.mix import MixConfig, run_mix
    from dydex.sim.contacts import contact_list

    cfg = MixConfig(
        checkpoint=args.checkpoint,
        thrower=args.thrower,
        catcher="expert",
        objects=args.objects,
        seed=args.seed,
        num_envs=args.num_envs,
        episodes=args.episodes,
        action_filter=tuple(args.action_filter),
    )
    per_env = -(-args.episodes // args.num_envs)
    ended = collections.Counter()
    contacts = collections.Counter()

    def count_contacts(env, ids: np.ndarray) -> None:
        unintended = env.failure_masks()["unintended_contact"]
        for e in ids:
            ended[int(e)] += 1
            if ended[int(e)] > per_env or not unintended[e]:  # run_mix counts the first per_env
                continue
            group, local = env.groups.locate(int(e))
            for c in contact_list(group.scene.model, group.sim.get_data(local)):
                if "object" not in c.geom1 and "object" not in c.geom2:
                    contacts[" / ".join(sorted((c.geom1, c.geom2)))] += 1

    # ScriptedCatcherConfig's own checks name a bad value.
    r = run_mix(
        cfg, catcher=ScriptedCatcherConfig(**changes), before_reset=count_contacts if args.contacts else None
    )
    out = {
        "episodes": r["episodes"],
        "success": r["success"],
        "failures": {k: v for k, v in r["failures"].items() if v},
    }
    if args.contacts:
        out["unintended_contacts"] = dict(contacts.most_common())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=Path("checkpoints/mappo_cpu_geometric"))
    ap.add_argument("--thrower", choices=("student", "expert"), default="student")
    ap.add_argument("--objects", default="train")
    ap.add_argument("--episodes", type=int, default=432)
    ap.add_argument("--num-envs", type=int, default=36)
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--action-filter", type=float, nargs=2, default=(0.5, 0.35))
    ap.add_argument("--set", nargs="+", default=["base"], help='"base" or NAME=VALUE, one variant each')
    ap.add_argument("--contacts", action="store_true", help="list the contacts that end unintended_contact")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    for name in ("episodes", "num_envs"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    results = {}
    for label, changes in [parse_setting(s) for s in args.set]:
        r = results[label] = rollout(args, changes)
        fails = r["failures"] or "no failures"
        line = f"{label:24s} success {100 * r['success']:5.1f} % of {r['episodes']}; {fails}"
        print(line + (f"; arm contacts {r['unintended_contacts']}" if args.contacts else ""), flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        config = {k: str(v) for k, v in vars(args).items()}
        args.json.write_text(json.dumps({"config": config, "results": results}))


if __name__ == "__main__":
    main()
