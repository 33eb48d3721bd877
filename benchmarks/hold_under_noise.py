"""How long a caught object stays in the catcher's hand under exploration-like action noise.

Every episode starts with the object at rest in the catcher's palm (`catch_start_prob` 1). Both
agents act with zero-mean actions plus white Gaussian noise of std `sigma` on the chosen action
dims (what a PPO policy of that sigma does around a mean of "hold still"), the catcher's hand
offset by `--hand`; the arm commands go through the env's low-pass filter of weight `--filter`
(1: none). Counted over the first episode of every env: held to the time-out (the env's success)
and the failures. The numbers quoted in docs/env.md come from:

    python benchmarks/hold_under_noise.py --sigma 0 --dims none
    python benchmarks/hold_under_noise.py --sigma 0.02 --dims catcher_shoulder_elbow
    python benchmarks/hold_under_noise.py --sigma 0.05 --dims catcher_shoulder_elbow
    python benchmarks/hold_under_noise.py --sigma 0.05 --dims all --filter 0.1 --hand 0.3
    python benchmarks/hold_under_noise.py --sigma 0 --dims none --grip --objects train
    python benchmarks/hold_under_noise.py --sigma 0 --dims none --grip --objects unseen
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import AGENTS, HandoverEnv

DIMS = {
    "none": {},
    "all": {"thrower": slice(0, 13), "catcher": slice(0, 13)},
    "catcher_arm": {"catcher": slice(0, 7)},
    "catcher_shoulder_elbow": {"catcher": slice(0, 4)},
    "catcher_wrist": {"catcher": slice(4, 7)},
    "catcher_hand": {"catcher": slice(7, 13)},
    "thrower": {"thrower": slice(0, 13)},
}


def grip_action(env: HandoverEnv) -> np.ndarray:
    """The catcher's normalised hand action for the grasp's finger targets. Shape: (6,)."""
    import mujoco

    from dydex.assets.robot import AGENT_SIDES, grip_targets

    idx = env.indices["catcher"]
    model = env.groups[0].sim.model
    lo, hi = idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, int(i)) for i in idx.actuators[idx.hand]]
    targets = grip_targets(AGENT_SIDES["catcher"])
    return np.array([2.0 * (targets[n] - a) / (b - a) - 1.0 for n, a, b in zip(names, lo, hi, strict=True)])


def run(
    sigma: float,
    dims: str,
    filter_weight: float,
    hand: float,
    envs: int,
    seed: int,
    objects: str = "train",
    grip: bool = False,
) -> dict:
    cfg = EnvConfig(
        num_envs=envs,
        objects=objects,
        catch_start_prob=1.0,
        action_filter=(filter_weight, filter_weight),
        randomization=RandomizationConfig(enabled=True),
    )
    env = HandoverEnv(cfg, seed=seed)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    hand_action = grip_action(env) if grip else np.full(6, hand)
    finished = np.zeros(envs, dtype=bool)
    held = 0
    failures: Counter = Counter()
    while not finished.all():
        actions = {a: np.zeros((envs, 13)) for a in AGENTS}
        actions["catcher"][:, 7:] = hand_action
        for agent, cols in DIMS[dims].items():
            actions[agent][:, cols] += rng.normal(0.0, sigma, (envs, cols.stop - cols.start))
        _, _, _, _, info = env.step(actions)
        new = info["done"] & ~finished
        held += int(info["success"][new].sum())
        for name, mask in info["failure_masks"].items():
            failures[name] += int((mask & new).sum())
        finished |= info["done"]
    env.close()
    return {"held": held, "episodes": envs, "failures": dict(failures)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigma", type=float, default=0.05)
    parser.add_argument("--dims", choices=sorted(DIMS), default="catcher_arm")
    parser.add_argument("--filter", type=float, default=1.0, help="arm command filter weight, 1: none")
    parser.add_argument("--hand", type=float, default=0.0, help="catcher hand action offset")
    parser.add_argument("--grip", action="store_true", help="catcher hand at the grasp's finger targets")
    parser.add_argument("--objects", default="train")
    parser.add_argument("--envs", type=int, default=36)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    r = run(args.sigma, args.dims, args.filter, args.hand, args.envs, args.seed, args.objects, args.grip)
    hand = "grip" if args.grip else args.hand
    print(
        f"{args.objects}: sigma {args.sigma} on {args.dims}, filter {args.filter}, hand {hand}: "
        f"held {r['held']} of {r['episodes']}; failures {r['failures']}"
    )


if __name__ == "__main__":
    main()
