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
    """Success, failure counts and (with `--contacts`) the contacts that ended episodes."""
    from dydex.envs.handover import HandoverEnv
    from dydex.envs.privileged import PrivilegedState
    from dydex.eval.evaluate import PolicyPair
    from dydex.experts.catcher import ScriptedCatcher, ScriptedCatcherConfig
    from dydex.experts.mix import MixConfig
    from dydex.experts.pair import ThrowerExpert
    from dydex.sim.contacts import contact_list

    mix = MixConfig(
        checkpoint=args.checkpoint,
        objects=args.objects,
        seed=args.seed,
        num_envs=args.num_envs,
        episodes=args.episodes,
        action_filter=tuple(args.action_filter),
    )
    env = HandoverEnv(mix.env_config(), seed=args.seed)
    students = PolicyPair(args.checkpoint, env) if args.thrower == "student" else None
    thrower = ThrowerExpert(env, None, seed=args.seed) if args.thrower == "expert" else None
    catcher = ScriptedCatcher(env, ScriptedCatcherConfig(**changes))  # its own checks name a bad value
    last_contacts: dict[int, list[tuple[str, str]]] = {}
    if args.contacts:

        def keep_contacts(env_ids: np.ndarray) -> None:
            for e in env_ids:
                group, local = env.groups.locate(int(e))
                data = group.sim.get_data(local)
                last_contacts[int(e)] = [(c.geom1, c.geom2) for c in contact_list(group.scene.model, data)]

        env.before_reset = keep_contacts
    obs = env.reset(seed=args.seed)
    per_env = -(-args.episodes // args.num_envs)
    finished = np.zeros(env.num_envs, dtype=int)
    episodes = success = 0
    failures: collections.Counter = collections.Counter()
    contacts: collections.Counter = collections.Counter()
    while (finished < per_env).any():
        state = PrivilegedState.from_env(env)
        if students is not None:
            actions, _ = students.act(env, obs)
        else:
            actions = {"thrower": thrower.act(state)}
        actions["catcher"] = catcher.act(state)
        last_contacts.clear()
        obs, _, _, _, info = env.step(actions)
        counted = info["done"] & (finished < per_env)
        episodes += int(counted.sum())
        success += int((info["success"] & counted).sum())
        for k, m in info["failure_masks"].items():
            failures[k] += int((m & counted).sum())
        for e in np.flatnonzero(info["failure_masks"]["unintended_contact"] & counted):
            for pair in last_contacts.get(int(e), []):
                if "object" not in pair[0] and "object" not in pair[1]:
                    contacts[" / ".join(sorted(pair))] += 1
        finished += info["done"]
    env.close()
    kept = {k: v for k, v in failures.items() if v}
    out = {"episodes": episodes, "success": success / episodes, "failures": kept}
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
