"""Where pi*'s throws lose against its teacher: within 5 cm, per randomisation component.

pi* is cloned from the scripted thrower's teacher form (`demos.thrower_config.teacher_config`);
`dydex bc eval` compares it with the human-variable form that records the demonstrations. This
script measures pi*, the teacher form, the human-variable form and the teacher form reading the
arm's angles from the thrower's observation as pi* does (`observed_q`) on the same seeds and targets
(`dydex bc eval`'s env: the catcher holding still, the thrower's arm filter pi* acts under),
with randomisation on, off, and on with one component off at a time, so that the gap between pi*
and its teacher is split by what causes it.

    python benchmarks/pi_star_gap.py --checkpoint checkpoints/human/policy.pt --episodes-per-object 20 \
        --action-filter 0.5
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

VARIANTS = {
    "randomisation on": {},
    "randomisation off": {"enabled": False},
    "observation noise off": {"obs_noise_std": 0.0, "obs_bias_std": 0.0},
    "action noise off": {"action_noise_std": 0.0, "action_bias_std": 0.0},
    "joint damping fixed": {"joint_damping": False},
    "joint stiffness fixed": {"joint_stiffness": False},
    "object mass fixed": {"object_mass": False},
}
"""Each variant's fields of `RandomizationConfig` (the defaults otherwise)."""


def main() -> None:
    from dydex.demos.evaluate import make_env, run_episodes, scripted_thrower_fn, summarize
    from dydex.demos.scripted import ScriptedThrowerConfig
    from dydex.demos.thrower_config import teacher_config
    from dydex.envs.config import RandomizationConfig
    from dydex.policies.human import acting_action_filter, human_thrower_fn, load_human_policy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=Path("checkpoints/human/policy.pt"))
    ap.add_argument("--objects", default="train")
    ap.add_argument("--episodes-per-object", type=int, default=10)
    ap.add_argument("--num-envs", type=int, default=18)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--throwers", nargs="+", default=None, help="a subset of the columns (default: all)")
    ap.add_argument(
        "--action-filter", type=float, default=None, help="the thrower's filter weight (default: pi*'s own)"
    )
    ap.add_argument("--json", type=Path, default=None, help="write the table here as JSON")
    args = ap.parse_args()
    if args.episodes_per_object < 1 or args.num_envs < 1:
        ap.error("--episodes-per-object and --num-envs must be >= 1")
    if args.action_filter is not None and not 0.0 < args.action_filter <= 1.0:
        ap.error(f"--action-filter must be in (0, 1], got {args.action_filter}")

    policy = load_human_policy(args.checkpoint)
    weight = acting_action_filter(args.checkpoint) if args.action_filter is None else args.action_filter
    throwers = {
        "pi*": lambda env: human_thrower_fn(policy),
        "teacher form": lambda env: scripted_thrower_fn(env, teacher_config(), args.seed),
        "human-variable form": lambda env: scripted_thrower_fn(env, ScriptedThrowerConfig(), args.seed),
        "teacher form on the observed q": lambda env: scripted_thrower_fn(
            env, dataclasses.replace(teacher_config(), observed_q=True), args.seed
        ),
    }
    if args.throwers is not None:
        unknown = set(args.throwers) - set(throwers)
        if unknown:
            ap.error(f"--throwers: unknown {sorted(unknown)}; choose from {list(throwers)}")
        throwers = {k: v for k, v in throwers.items() if k in args.throwers}
    rows = {}
    print(f"pi* {args.checkpoint}, the thrower's arm filter {weight:g}, seed {args.seed}")
    print("| variant | " + " | ".join(throwers) + " |")
    print("|---|" + "---|" * len(throwers))
    for name in args.variants:
        randomization = dataclasses.replace(RandomizationConfig(), **VARIANTS[name])
        row = {}
        for who, make in throwers.items():
            env = make_env(args.objects, args.num_envs, randomization, 0, args.seed, action_filter=weight)
            s = summarize(run_episodes(env, make(env), args.episodes_per_object, args.seed))["all"]
            row[who] = {
                "within_5cm": s.closest_within[0.05],
                "median_closest_m": s.median_closest,
                "throws": s.n,
            }
        rows[name] = row
        cells = " | ".join(
            f"{r['within_5cm']:.1%} ({100 * r['median_closest_m']:.1f} cm)" for r in row.values()
        )
        print(f"| {name} | {cells} |", flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        result = {"checkpoint": str(args.checkpoint), "seed": args.seed, "rows": rows}
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
