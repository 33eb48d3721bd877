"""The runtime: it reproduces the env's controls of the policy pair step for step; its history,
filter and guards (NaN, stale frame, watchdog) behave as documented; bad calls are refused."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dydex.deploy.runtime import Runtime
from dydex.deploy.safety import SafetyConfig
from dydex.envs.averages import track, visible_flags
from dydex.envs.handover import AGENTS, HandoverEnv
from dydex.eval.evaluate import PolicyPair, run_env_config

GEOMETRIC = Path(__file__).parents[2] / "checkpoints" / "mappo_cpu_geometric"


def _zero_q(rt: Runtime) -> dict[str, np.ndarray]:
    return {a: np.zeros(rt.n_joints[a]) for a in rt.agents}


def test_commands_equal_the_envs_controls_of_the_policy_pair(exports):
    # Randomisation off: no observation or action noise, so the runtime's inputs are the env's.
    env = HandoverEnv(
        run_env_config(GEOMETRIC, randomization=False, num_envs=2, objects="cube,sphere"), seed=2
    )
    assert env.cfg.action_filter[1] < 1.0  # the catcher's arm filter is exercised
    pair = PolicyPair(GEOMETRIC, env)
    runtimes = [Runtime(exports["geometric"], SafetyConfig(enforce=False)) for _ in range(2)]
    obs = env.reset(seed=2)
    f_part = env.layout.obs["thrower"]["f"]
    for step in range(40):
        cmds = [
            rt.step(
                obs["thrower"][i, f_part],
                {a: obs[a][i, env.layout.obs[a]["q"]] for a in AGENTS},
                {a: env.joint_vel(a)[i] for a in AGENTS},
                env.target[i],
                (step + 1) * rt.dt,
            )
            for i, rt in enumerate(runtimes)
        ]
        obs, _, _, _, info = env.step(pair.act(env, obs)[0])
        ctrl = env.gather("ctrl")  # what the env applied on this step (a reset sets the keyframe's)
        for i in np.flatnonzero(~info["done"]):
            cmd = cmds[i]
            for a in AGENTS:
                idx = env.indices[a]
                np.testing.assert_allclose(cmd.arm_velocity[a], ctrl[i, idx.actuators[idx.arm]], atol=1e-4)
                np.testing.assert_allclose(cmd.hand_position[a], ctrl[i, idx.actuators[idx.hand]], atol=1e-4)
        for i in np.flatnonzero(info["done"]):
            runtimes[i].reset()  # the env started a new episode there
    env.close()


def test_history_fills_on_the_first_frame_then_shifts_and_repeats_on_a_dropped_one(exports):
    rt = Runtime(exports["geometric"])
    q = _zero_q(rt)
    f0, f1 = np.full(8, 0.1), np.full(8, 0.2)
    rt.step(f0, q, q, np.zeros(3), rt.dt)
    np.testing.assert_array_equal(rt.history, np.tile(f0, (rt.manifest.history, 1)))
    rt.step(f1, q, q, np.zeros(3), 2 * rt.dt)
    np.testing.assert_array_equal(rt.history[:2], [f1, f0])
    cmd = rt.step(None, q, q, np.zeros(3), 3 * rt.dt)  # one frame lost: f_t repeats, no hold
    np.testing.assert_array_equal(rt.history[:3], [f1, f1, f0])
    assert not cmd.hold
    rt.reset()
    assert rt.history is None


def test_a_nan_joint_reading_holds_the_pose_at_the_acceleration_limit(exports):
    rt = Runtime(exports["geometric"], SafetyConfig(joint_margin=0.0, clearance=0.0))
    q, f = _zero_q(rt), np.full(8, 0.3)
    for k in range(1, 4):
        good = rt.step(f, q, q, np.zeros(3), k * rt.dt)
    bad_q = {a: v.copy() for a, v in q.items()}
    bad_q["thrower"][0] = np.nan
    held = rt.step(f, bad_q, q, np.zeros(3), 4 * rt.dt)
    assert held.hold and held.interventions["nonfinite_input"] == 1
    for a in rt.agents:
        a_step = rt.v_max[a] / rt.safety.accel_time * rt.dt
        want = np.sign(good.arm_velocity[a]) * np.maximum(np.abs(good.arm_velocity[a]) - a_step, 0.0)
        np.testing.assert_allclose(held.arm_velocity[a], want, atol=1e-12)
        np.testing.assert_array_equal(held.hand_position[a], good.hand_position[a])
    assert rt.totals["nonfinite_input"] == 1


def test_a_frozen_frame_turns_stale_and_frames_that_stop_trip_the_watchdog(exports):
    cfg = SafetyConfig(max_frame_age=0.05, watchdog_s=0.1)
    rt = Runtime(exports["geometric"], cfg)
    q, f = _zero_q(rt), np.full(8, 0.3)
    dt = rt.dt
    rt.step(f, q, q, np.zeros(3), dt)
    # The camera re-delivers the frame captured at dt: acted on until it is older than 50 ms.
    ages = {k: rt.step(f, q, q, np.zeros(3), k * dt, frame_time=dt) for k in range(2, 7)}
    assert [c.interventions["stale_input"] for c in ages.values()] == [0, 0, 0, 1, 1]  # 83 ms at k = 6
    rt.reset()
    rt.step(f, q, q, np.zeros(3), 10 * dt)
    dog = [rt.step(None, q, q, np.zeros(3), k * dt).interventions["watchdog"] for k in range(11, 19)]
    assert dog == [0, 0, 0, 0, 0, 0, 1, 1]  # more than 100 ms since the last frame from k = 17
    assert rt.step(f, q, q, np.zeros(3), 19 * dt).hold is False


def test_bad_calls_are_refused_naming_the_input(exports):
    rt = Runtime(exports["rgb"])
    q = _zero_q(rt)
    with pytest.raises(ValueError, match=r"frame must be a uint8 image of shape \(96, 96, 3\)"):
        rt.step(np.zeros((64, 64, 3), np.uint8), q, q, np.zeros(3), 0.1)
    with pytest.raises(ValueError, match=r"q\['thrower'\] must have shape \(13,\)"):
        rt.step(None, {"thrower": np.zeros(5), "catcher": np.zeros(13)}, q, np.zeros(3), 0.1)
    with pytest.raises(ValueError, match=r"p_target must have shape \(3,\)"):
        rt.step(None, q, q, np.zeros(2), 0.1)
    flat = np.zeros(26)
    rt.step(np.zeros((96, 96, 3), np.uint8), flat, flat, np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="t must increase"):
        rt.step(None, q, q, np.zeros(3), 0.1)
    clone = rt.clone()
    assert clone.history is None and clone.steps == 0 and rt.steps == 1


def test_the_default_run_config_is_read_not_assumed(exports):
    # The manifest's filter and history are the run's, whatever they are.
    run_env = run_env_config(GEOMETRIC)
    rt = Runtime(exports["geometric"])
    assert [rt.filter[a] for a in AGENTS] == list(run_env.action_filter)
    assert rt.manifest.history == run_env.history
    assert dataclasses.asdict(rt.safety) == dataclasses.asdict(SafetyConfig())


@pytest.mark.parametrize(
    "memory",
    [
        dict(thrower_history=3),  # the thrower sees q_t, q_{t-1}, q_{t-2}
        dict(averaged=("thrower.q", "thrower.f", "catcher.p_target", "catcher.tau_f")),  # running averages
        dict(averaged=("thrower.f", "catcher.tau_f"), average_weight=0.3, average_trend=0.05),  # trackers
        # the last filtered arm command, the catcher's expert acting through its filter
        dict(command_obs=("thrower", "catcher"), action_filter=(0.5, 0.35), invert_filter=("catcher",)),
    ],
)
def test_an_observation_with_memory_gets_the_envs_values(tmp_path, memory):
    # A tiny student whose observations keep something of earlier steps (EnvConfig.thrower_history,
    # EnvConfig.averaged): the runtime keeps the same from the readings it is given.
    from dydex.demos.scripted import ScriptedThrowerConfig
    from dydex.deploy.export import ExportConfig, export
    from dydex.experts.distill import ExpertDistillConfig, distill_experts

    cfg = ExpertDistillConfig(
        out=tmp_path / "run", objects="cube", num_envs=1, rounds=1, steps_per_round=4, epochs=1,
        minibatch_size=4, thrower=ScriptedThrowerConfig(rehearsals=1), **{"thrower_history": 1, **memory},
    )  # fmt: skip
    run = distill_experts(cfg)
    export(ExportConfig(checkpoint=run, out=tmp_path / "export"))
    env = HandoverEnv(run_env_config(run, randomization=False, num_envs=1, objects="cube"), seed=4)
    pair = PolicyPair(run, env)
    rt = Runtime(tmp_path / "export", SafetyConfig(enforce=False))
    obs = env.reset(seed=4)
    f_part = env.layout.obs["thrower"]["f"]
    for step in range(12):
        cmd = rt.step(
            obs["thrower"][0, f_part],
            {a: obs[a][0, env.layout.obs[a]["q"]] for a in AGENTS},
            {a: env.joint_vel(a)[0] for a in AGENTS},
            env.target[0],
            (step + 1) * rt.dt,
        )
        obs, _, _, _, info = env.step(pair.act(env, obs)[0])
        assert not info["done"][0]
        idx = env.indices["thrower"]
        ctrl = env.gather("ctrl")[0, idx.actuators[idx.arm]]
        np.testing.assert_allclose(cmd.arm_velocity["thrower"], ctrl, atol=1e-4)
    # The runtime's frames are the readings it was given, newest first; its averages are the env's.
    q = env.layout.obs["thrower"]
    if "command_obs" in memory:
        for a in AGENTS:
            np.testing.assert_allclose(
                rt.arm_filter[a], env.layout.obs[a].read(obs[a][0], "arm_cmd"), atol=1e-4
            )
    elif "thrower_history" in memory:
        assert q.size("q_prev") == 26
        np.testing.assert_allclose(rt.q_frames["thrower"].reshape(-1), q.read(obs["thrower"][0], "q_prev"))
    else:
        tracked = {p.split(".")[1] for p in memory["averaged"] if p.startswith("catcher.")}
        assert set(rt.averages["catcher"]) == tracked
        # The runtime folded in the readings up to the last step; the env has this step's too.
        w, b = memory.get("average_weight", 0.1), memory.get("average_trend", 0.0)
        level, trend = rt.averages["thrower"]["f"]
        f = q.read(obs["thrower"][0], "f")
        m, v = track(level[None], trend[None], f[None], w, b, visible_flags("thrower", "f", 8))
        np.testing.assert_allclose(m[0], q.read(obs["thrower"][0], "f_avg"), atol=1e-9)
        if b > 0:
            np.testing.assert_allclose(v[0], q.read(obs["thrower"][0], "f_vel"), atol=1e-9)
            assert np.abs(v[0]).max() > 0  # the object moves in the image
