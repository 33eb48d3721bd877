"""Control steps per second of `HandoverEnv` next to the raw physics limit of the same scene.

Env: the cube scene, geometric features, actions pre-drawn so that drawing them is not timed, domain
randomisation off by default (the raw loop simulates the nominal model; randomised masses,
stiffnesses and contact damping make the physics itself ~25% slower) or on (`--randomization on`,
the training default). Two workloads:

* random: uniform actions in [-1, 1]. Episodes end after ~10 control steps (unintended contact,
  object out of view, ...), so the env's resets (keyframe, randomisation, forward) are a large part
  of what is timed, as early in training;
* still: zero actions (arms hold still, hands at mid-range). Episodes run to the time limit
  (180 control steps), so this is the per-step cost with almost no resets.

Raw limit: a plain `mujoco.mj_step` loop on one MjData of the same compiled scene, with the
controls the env's action mapping gives for the workload (uniform in the actuators' ranges, or
their midpoints), held for `decimation` substeps and reset to the grasp keyframe every L control
steps (L: the env's mean episode length under the workload, measured at start; resets untimed).
One control step = `decimation` physics steps.

Figure of merit, per thread: env steps/s / (raw control steps/s x min(threads, envs)); goal >= 0.8.
Each env measurement is paired with a raw one taken just before it (same machine load); every
number is the median over `--repeats` pairs.

    python benchmarks/env_throughput.py                  # full run
    python benchmarks/env_throughput.py --quick          # short run
    python benchmarks/env_throughput.py --out docs/benchmarks_env.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from dydex.assets.scene import build_scene
from dydex.envs import EnvConfig, HandoverEnv, RandomizationConfig

OBJECT = "cube"
WORKLOADS = ("random", "still")
WARMUP = 10  # untimed batched steps per measurement
ACTION_POOL = 64  # pre-drawn action sets, cycled


@dataclass
class Row:
    workload: str
    randomization: bool
    num_envs: int
    threads: int
    env_rate: float  # env control steps/s, all envs together
    raw_rate: float  # raw control steps/s, one MjData, one thread
    ratio: float  # env / (raw x threads in use)
    sim_share: float  # share of the env's step time inside BatchedSim.step


def _env(num_envs: int, threads: int, randomization: bool = False) -> HandoverEnv:
    cfg = EnvConfig(
        num_envs=num_envs,
        objects=OBJECT,
        num_threads=threads,
        feature_source="geometric",
        randomization=RandomizationConfig(enabled=randomization),
    )
    return HandoverEnv(cfg, seed=0)


def _actions(workload: str, num_envs: int, rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
    """ACTION_POOL action dicts, per agent Shape: (num_envs, 13)."""
    if workload == "still":
        return [{a: np.zeros((num_envs, 13)) for a in HandoverEnv.possible_agents}] * ACTION_POOL
    return [
        {a: rng.uniform(-1.0, 1.0, (num_envs, 13)) for a in HandoverEnv.possible_agents}
        for _ in range(ACTION_POOL)
    ]


def _raw_ctrls(workload: str, model: mujoco.MjModel, rng: np.random.Generator) -> np.ndarray:
    """The controls the env's action mapping gives for the workload. Shape: (ACTION_POOL, nu)."""
    lo, hi = model.actuator_ctrlrange.T
    if workload == "still":
        # action 0: arm velocity 0 (symmetric ranges), hand at the middle of its range
        return np.tile((lo + hi) / 2.0, (ACTION_POOL, 1))
    return rng.uniform(lo, hi, (ACTION_POOL, model.nu))


class _SimTimer:
    """Accumulates the wall time spent in each object batch's `BatchedSim.step` (wraps it)."""

    def __init__(self, env: HandoverEnv) -> None:
        self.elapsed = 0.0
        # the env's object batches are internal; without them the share reads 0
        self._sims = [group.sim for group in getattr(env, "_groups", [])]
        for sim in self._sims:
            sim.step = self._wrap(sim.step)

    def _wrap(self, step):
        def timed(*args, **kwargs):
            start = time.perf_counter()
            step(*args, **kwargs)
            self.elapsed += time.perf_counter() - start

        return timed

    def remove(self) -> None:
        for sim in self._sims:
            del sim.step  # the instance wrapper; the class method shows again


def episode_length(workload: str) -> int:
    """Mean episode length of the env under a workload (control steps), from a short run."""
    env = _env(64, 1)
    env.reset(seed=1)
    lengths: list[int] = []
    actions = _actions(workload, 64, np.random.default_rng(1))
    for i in range(env.max_episode_length + 12):
        info = env.step(actions[i % ACTION_POOL])[4]
        lengths += list(info["episode_length"][info["done"]])
    env.close()
    return max(1, int(round(np.mean(lengths)))) if lengths else env.max_episode_length


def time_raw(
    model: mujoco.MjModel, ctrls: np.ndarray, decimation: int, episode: int, control_steps: int
) -> float:
    """Control steps/s of a plain mj_step loop on one MjData, reset to the keyframe every `episode` steps."""
    data = mujoco.MjData(model)
    key = model.key("grasp").id
    elapsed, done = 0.0, 0
    while done < control_steps:
        mujoco.mj_resetDataKeyframe(model, data, key)
        mujoco.mj_forward(model, data)
        start = time.perf_counter()
        for i in range(episode):
            data.ctrl[:] = ctrls[(done + i) % ACTION_POOL]
            for _ in range(decimation):
                mujoco.mj_step(model, data)
        elapsed += time.perf_counter() - start
        done += episode
    return done / elapsed


def time_env(env: HandoverEnv, actions: list[dict[str, np.ndarray]], steps: int) -> tuple[float, float]:
    """Env control steps/s (all envs together) and the share of that time spent in BatchedSim.step."""
    env.reset(seed=0)
    for i in range(WARMUP):
        env.step(actions[i % ACTION_POOL])
    timer = _SimTimer(env)
    start = time.perf_counter()
    for i in range(steps):
        env.step(actions[i % ACTION_POOL])
    elapsed = time.perf_counter() - start
    timer.remove()
    return steps * env.num_envs / elapsed, timer.elapsed / elapsed


def measure(
    model: mujoco.MjModel,
    workload: str,
    randomization: bool,
    num_envs: int,
    threads: int,
    repeats: int,
    env_steps: int,
    episode: int,
) -> Row:
    env = _env(num_envs, threads, randomization)
    decimation = env.cfg.decimation
    actions = _actions(workload, num_envs, np.random.default_rng(0))
    batched_steps = max(env_steps // num_envs, 4 * WARMUP)
    raw_steps = max(2 * episode, min(env_steps, 4000))
    in_use = min(threads, num_envs)  # one env cannot use two threads
    env_rates, raw_rates, ratios, shares = [], [], [], []
    for r in range(repeats):
        raw = time_raw(
            model, _raw_ctrls(workload, model, np.random.default_rng(r)), decimation, episode, raw_steps
        )
        rate, share = time_env(env, actions, batched_steps)
        env_rates.append(rate)
        raw_rates.append(raw)
        ratios.append(rate / (raw * in_use))
        shares.append(share)
    env.close()
    med = statistics.median
    return Row(
        workload, randomization, num_envs, threads, med(env_rates), med(raw_rates), med(ratios), med(shares)
    )


def table(rows: list[Row]) -> str:
    lines = [
        "| actions | randomisation | envs | threads | env steps/s | raw control steps/s (1 thread) "
        "| env / (raw x threads) | in BatchedSim.step |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.workload} | {'on' if r.randomization else 'off'} | {r.num_envs} | {r.threads} | "
            f"{r.env_rate:,.0f} | {r.raw_rate:,.0f} | {r.ratio:.2f} | {r.sim_share:.0%} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 64, 256])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--actions", nargs="+", choices=WORKLOADS, default=list(WORKLOADS))
    parser.add_argument("--randomization", nargs="+", choices=("off", "on"), default=["off"])
    parser.add_argument("--repeats", type=int, default=5, help="measurement pairs per row (default 5)")
    parser.add_argument("--steps", type=int, help="env steps per measurement (default 16384, quick 2048)")
    parser.add_argument("--quick", action="store_true", help="a short run: shorter measurements")
    parser.add_argument("--out", help="also write the Markdown to this file")
    args = parser.parse_args()
    args.steps = args.steps or (2048 if args.quick else 16384)

    load_before = os.getloadavg()[0]  # a shared machine: other work skews the 2-thread rows most
    model = build_scene(OBJECT).model
    decimation = EnvConfig().decimation
    episodes = {w: episode_length(w) for w in args.actions}
    rows = [
        measure(model, w, dr == "on", n, t, args.repeats, args.steps, episodes[w])
        for w in args.actions
        for dr in args.randomization
        for n in args.envs
        for t in args.threads
    ]
    command = " ".join(["python benchmarks/env_throughput.py", *sys.argv[1:]])
    lengths = ", ".join(f"{w} {episodes[w]}" for w in args.actions)
    markdown = "\n".join(
        [
            "## Environment throughput",
            "",
            f"Scene: {OBJECT}, nq {model.nq}, nv {model.nv}, nu {model.nu}, physics "
            f"{1 / model.opt.timestep:.0f} Hz, decimation {decimation} "
            f"(control {1 / (model.opt.timestep * decimation):.0f} Hz). "
            f"MuJoCo {mujoco.__version__}, {os.cpu_count()} logical CPUs "
            f"({platform.processor() or platform.machine()}).",
            "",
            "`HandoverEnv.step` (geometric features; resets included), in env "
            "control steps per second of all envs together, next to a raw `mj_step` loop on one MjData of "
            "the same scene with the same controls, timed just before each measurement and counted in "
            "control steps. *random*: uniform random actions; *still*: zero actions. Mean episode length "
            f"(control steps): {lengths}. Ratio: env / (raw x min(threads, envs)); goal >= 0.8. "
            "*randomisation*: the env's domain randomisation (the raw loop always runs the nominal model). "
            "*in BatchedSim.step*: share of the env's time spent stepping the physics. "
            f"Medians of {args.repeats} pairs of {args.steps} env steps (at least {4 * WARMUP} batched "
            f"steps) after {WARMUP} warm-up steps.",
            "",
            table(rows),
            "",
            f"Command: `{command}`. 1-minute load average {load_before:.2f} before the run, "
            f"{os.getloadavg()[0]:.2f} after (the run itself adds up to its thread count).",
            "",
        ]
    )
    print(markdown)
    if args.out:
        with open(args.out, "w") as f:
            f.write(markdown)


if __name__ == "__main__":
    main()
