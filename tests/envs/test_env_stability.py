"""Long random-action run of the batched env: no NaN/Inf ever reaches obs, rewards or state.

Random actions are the harshest routine input (full-speed arm velocity targets, fingers slammed
open and shut, many short episodes), so they exercise contacts and resets far more than a policy.
A simulation MuJoCo had to rescue (`BatchedSim.unstable`) must end its episode with zero reward
and be counted; the counts are printed (`pytest -s`) and attached to the test report.
"""

from __future__ import annotations

import time

import numpy as np

from dydex.envs import EnvConfig, HandoverEnv

NUM_ENVS = 100
STEPS = 1000  # NUM_ENVS * STEPS = 1e5 env steps (2e5 physics steps)


def _finite(name: str, value: np.ndarray, step: int) -> None:
    bad = ~np.isfinite(value)
    assert not bad.any(), (
        f"{name} holds NaN/Inf at step {step} in envs {np.flatnonzero(bad.any(axis=-1))[:10]}"
    )


def test_random_actions_1e5_env_steps(record_property) -> None:
    start = time.perf_counter()
    env = HandoverEnv(EnvConfig(num_envs=NUM_ENVS, objects="train"), seed=0)
    obs = env.reset(seed=0)
    rng = np.random.default_rng(0)
    unstable = episodes = successes = 0
    for step in range(STEPS):
        actions = {a: rng.uniform(-1.0, 1.0, (NUM_ENVS, 13)) for a in env.possible_agents}
        obs, rewards, terminated, truncated, info = env.step(actions)
        for a in env.possible_agents:
            _finite(f"obs[{a}]", obs[a], step)
            _finite(f"reward[{a}]", rewards[a], step)
        _finite("state", env.state(), step)
        if "final_obs" in info:
            for a in env.possible_agents:
                _finite(f"final_obs[{a}]", info["final_obs"][a][info["done"]], step)
            _finite("final_state", info["final_state"][info["done"]], step)
        if info["unstable"]:
            # A rescued simulation ends its episode unrewarded (info has only the count, not the mask).
            ended_unrewarded = terminated["thrower"] & (rewards["thrower"] == 0.0)
            assert ended_unrewarded.sum() >= info["unstable"]
        unstable += info["unstable"]
        episodes += int(info["done"].sum())
        successes += int(info["success"].sum())
    elapsed = time.perf_counter() - start
    assert env.unstable_count == unstable
    assert episodes > NUM_ENVS  # random actions end episodes quickly: resets were exercised
    summary = (
        f"{NUM_ENVS * STEPS} env steps in {elapsed:.1f} s: {episodes} episodes, "
        f"{unstable} unstable resets, {successes} successes"
    )
    print(summary)
    record_property("stability", summary)
    record_property("unstable_resets", unstable)
    env.close()


def test_diverged_simulation_is_reported_not_propagated() -> None:
    """A simulation driven to NaN ends its episode unrewarded and counted; nothing non-finite leaks out."""
    env = HandoverEnv(EnvConfig(num_envs=2, objects="cube", num_threads=1), seed=0)
    env.reset(seed=0)
    sim = env.groups[0].sim  # the only object batch
    sim.qvel[0] = np.nan  # MuJoCo flags the bad state and resets this simulation inside mj_step
    hold = {a: np.zeros((2, 13)) for a in env.possible_agents}
    obs, rewards, terminated, truncated, info = env.step(hold)
    assert info["unstable"] == 1 and env.unstable_count == 1
    assert terminated["thrower"][0] and not terminated["thrower"][1]
    assert rewards["thrower"][0] == 0.0
    for a in env.possible_agents:
        _finite(f"obs[{a}]", obs[a], 0)
        _finite(f"final_obs[{a}]", info["final_obs"][a], 0)
    _finite("state", env.state(), 0)
    _finite("final_state", info["final_state"], 0)
    assert not sim.unstable().any()  # the diverged env was reset by the env
