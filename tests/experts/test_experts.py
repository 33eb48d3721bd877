"""The privileged experts: the crossing prediction, the pair's catches on fixed seeds, the thrower's
grasp, determinism and the eval entry point."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dydex.demos.trajectory import GRAVITY
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import HandoverEnv
from dydex.envs.privileged import PrivilegedState
from dydex.eval.evaluate import EvalConfig, evaluate
from dydex.experts import ExpertPair, ScriptedCatcher, ScriptedCatcherConfig, crossing
from dydex.experts.catcher import INTERCEPT, READY


def test_crossing_matches_the_analytic_parabola():
    p = np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 1.3]])
    v = np.array([[1.0, 0.5, 2.0], [0.0, 1.5, -0.5]])
    z = np.array([1.1, 1.2])
    t, point = crossing(p, v, z)
    # Hand-worked: 1 + 2 t - g t^2 / 2 = 1.1 -> t = (2 + sqrt(4 - 0.2 g)) / g (the later root).
    assert t[0] == pytest.approx((2.0 + np.sqrt(4.0 - 0.2 * GRAVITY)) / GRAVITY, abs=1e-12)
    assert t[0] == pytest.approx(0.349398, abs=1e-6)
    # Falling from 1.3 m at 0.5 m/s: 1.3 - 0.5 t - g t^2 / 2 = 1.2.
    assert t[1] == pytest.approx((-0.5 + np.sqrt(0.25 + 0.2 * GRAVITY)) / GRAVITY, abs=1e-12)
    for i in range(2):
        # The point is on the parabola at t, at the catch height.
        expect = p[i] + v[i] * t[i] - 0.5 * GRAVITY * t[i] ** 2 * np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(point[i], expect, atol=1e-12)
        assert point[i, 2] == pytest.approx(z[i])


def test_crossing_is_nan_where_the_apex_is_below_the_height():
    t, _ = crossing(np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.5]]), np.array([1.5]))
    assert np.isnan(t[0])  # apex 1 + 0.25 / (2 g) = 1.013 m


def _catches(seed: int, n: int = 18) -> np.ndarray:
    env = HandoverEnv(EnvConfig(num_envs=n, objects="train"), seed=seed)
    pair = ExpertPair(env, seed=seed)
    env.reset(seed=seed)
    success, done = np.zeros(n, bool), np.zeros(n, bool)
    while not done.all():
        actions, _ = pair.act(env)
        assert all(np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0) for a in actions.values())
        _, _, _, _, info = env.step(actions)
        first = info["done"] & ~done
        success[first] = info["success"][first]
        done |= info["done"]
    env.close()
    return success


def test_expert_pair_catches_on_fixed_seeds_and_is_deterministic():
    # Randomisation on, the 9 training objects twice each, seed 0: measured 17 of 18.
    a = _catches(seed=0)
    assert a.sum() >= 16
    np.testing.assert_array_equal(a, _catches(seed=0))


def test_thrower_grasp_holds_every_object_for_a_full_episode():
    for enabled in (False, True):
        env = HandoverEnv(
            EnvConfig(num_envs=18, objects="all", randomization=RandomizationConfig(enabled=enabled)), seed=1
        )
        env.reset(seed=1)
        alive = np.ones(env.num_envs, bool)
        for _ in range(env.max_episode_length):
            _, _, term, trunc, info = env.step(env.hold_action())
            alive &= ~term["thrower"]
        assert trunc["thrower"].all()
        held = alive & info["contact"]["thrower"]
        dropped = [env.objects[env.object_index[i]].name for i in np.flatnonzero(~held)]
        assert dropped == [], f"randomisation {enabled}: dropped {dropped}"
        env.close()


def test_privileged_state_is_the_true_state():
    env = HandoverEnv(EnvConfig(num_envs=2, objects="cube"), seed=0)
    env.reset(seed=0)
    state = PrivilegedState.from_env(env)
    np.testing.assert_array_equal(state.p_obj, env.object_pos)
    assert state.contact["catcher"].dtype == bool and not state.contact["catcher"].any()
    assert state.q["catcher"].shape == (2, 13) and state.qdot["thrower"].shape == (2, 13)
    np.testing.assert_array_equal(state.target, env.target)
    env.close()


def test_the_catcher_reacts_to_a_slow_lob_once_it_is_clear_of_the_thrower():
    """A steep lob comes toward the catcher at 0.4 m/s horizontally (the throws the catcher used to
    miss by waiting for 0.5 m/s); it is thrown once it has left the thrower's hand for 2 steps."""
    env = HandoverEnv(EnvConfig(num_envs=2, objects="cube"), seed=0)
    env.reset(seed=0)
    catcher = ScriptedCatcher(env)
    state = PrivilegedState.from_env(env)
    catcher.act(state)  # episode step 0: the ready pose is recorded
    toward = catcher.p_ready - state.palm_pos["thrower"]
    toward[:, 2] = 0.0
    toward /= np.linalg.norm(toward, axis=1, keepdims=True)
    lob = dataclasses.replace(
        state,
        p_obj=state.palm_pos["thrower"] + 0.1 * toward + np.array([0.0, 0.0, 0.15]),
        v_obj=0.4 * toward + np.array([0.0, 0.0, 1.0]),
        contact={"thrower": np.zeros(2, bool), "catcher": np.zeros(2, bool)},
    )
    phases = []
    for step in (1, 2, 3):
        catcher.act(dataclasses.replace(lob, episode_step=np.full(2, step)))
        phases.append(catcher.phase.copy())
    np.testing.assert_array_equal(phases[0], [READY, READY])  # one step without contact: a hop
    np.testing.assert_array_equal(phases[1], [INTERCEPT, INTERCEPT])
    slow = ScriptedCatcher(env, ScriptedCatcherConfig(release_speed=0.5))
    slow.act(state)
    for step in (1, 2, 3):
        slow.act(dataclasses.replace(lob, episode_step=np.full(2, step)))
    np.testing.assert_array_equal(slow.phase, [READY, READY])
    env.close()


def test_arriving_early_plans_as_for_the_object_that_much_further_along_its_arc():
    """With `arrive_early` x the intercept is the on-time one for the object x seconds later on the
    same parabola: the same meeting point and velocity there, x less time to it."""
    env = HandoverEnv(EnvConfig(num_envs=2, objects="cube"), seed=0)
    env.reset(seed=0)
    state = PrivilegedState.from_env(env)
    x, g = 0.05, np.array([0.0, 0.0, -9.81])
    early = ScriptedCatcher(env, ScriptedCatcherConfig(arrive_early=x))
    on_time = ScriptedCatcher(env, ScriptedCatcherConfig(arrive_early=0.0))
    plain = ScriptedCatcher(env, ScriptedCatcherConfig(arrive_early=0.0))  # for the object where it is
    for c in (early, on_time, plain):
        c.act(state)  # episode step 0: the ready pose
    toward = early.p_ready - state.palm_pos["thrower"]
    toward[:, 2] = 0.0
    toward /= np.linalg.norm(toward, axis=1, keepdims=True)
    p = state.palm_pos["thrower"] + 0.1 * toward + np.array([0.0, 0.0, 0.15])
    v = 0.8 * toward + np.array([0.0, 0.0, 1.5])
    free = {"thrower": np.zeros(2, bool), "catcher": np.zeros(2, bool)}
    later = dataclasses.replace(state, p_obj=p + v * x + 0.5 * g * x**2, v_obj=v + g * x, contact=free)
    now = dataclasses.replace(state, p_obj=p, v_obj=v, contact=free)
    for c, seen in ((early, now), (on_time, later), (plain, now)):
        for step in (1, 2):  # two steps without contact: thrown
            c.act(dataclasses.replace(seen, episode_step=np.full(2, step)))
    step3 = np.full(2, 3)
    a_early = early.act(dataclasses.replace(now, episode_step=step3))
    a_on_time = on_time.act(dataclasses.replace(later, episode_step=step3))
    np.testing.assert_array_equal(early.phase, [INTERCEPT, INTERCEPT])
    a_plain = plain.act(dataclasses.replace(now, episode_step=step3))
    assert np.abs(a_plain[:, :7] - a_early[:, :7]).max() > 1e-3  # arriving early moves the arm sooner
    np.testing.assert_allclose(a_early, a_on_time, rtol=0, atol=1e-9)
    np.testing.assert_allclose(early.predicted, on_time.predicted, rtol=0, atol=1e-9)
    env.close()


def test_catcher_config_validation():
    with pytest.raises(ValueError, match="ScriptedCatcherConfig.brake_time"):
        ScriptedCatcherConfig(brake_time=0.0)
    with pytest.raises(ValueError, match="ScriptedCatcherConfig.give"):
        ScriptedCatcherConfig(give=(0.5, 0.5))
    with pytest.raises(ValueError, match="ScriptedCatcherConfig.release_steps"):
        ScriptedCatcherConfig(release_steps=0)
    with pytest.raises(ValueError, match="ScriptedCatcherConfig.grip"):
        ScriptedCatcherConfig(grip=(1.0, 1.0))
    with pytest.raises(ValueError, match="ScriptedCatcherConfig.arrive_early"):
        ScriptedCatcherConfig(arrive_early=-0.01)
    with pytest.raises(ValueError, match="ScriptedCatcherConfig.landing"):
        ScriptedCatcherConfig(landing=(0.0,))


def test_eval_experts_writes_the_table(tmp_path):
    cfg = EvalConfig(
        experts=True, objects="cube,cylinder", episodes=2, envs_per_object=2, out=tmp_path, progress=False
    )
    result = evaluate(cfg)
    assert result["checkpoint"] == "experts"
    saved = json.loads((tmp_path / "eval.json").read_text())
    assert saved["table"]["average"]["episodes"] == 4
    assert saved["table"] == json.loads(json.dumps(result["table"]))
    assert "experts" in (tmp_path / "eval.md").read_text()
