"""The scripted thrower: plan structure, release kinematics, variability, and a real throw."""

import numpy as np
import pytest

from dydex.demos.episodes import Episode
from dydex.demos.evaluate import make_env, throw_distances
from dydex.demos.scripted import ScriptedThrower, ScriptedThrowerConfig


@pytest.fixture(scope="module")
def env():
    return make_env("cube", 1, randomize=False, num_threads=1, seed=0)


def plan(env, seed, **kw):
    env.reset(seed=0)
    thrower = ScriptedThrower(env, ScriptedThrowerConfig(**kw), seed=seed)
    thrower.plan(np.array([0]))
    return thrower


def test_plan_phases_and_release_kinematics(env):
    th = plan(env, seed=3, rehearsals=0)
    q = th.q_plan[0]
    q0 = env.gather("qpos")[0, th.arm_qpos]
    np.testing.assert_allclose(q[0], q0)  # rests in the grasp pose first
    k_r, k_p = th.release_step[0], th.plateau_step[0]
    assert k_r - k_p == th.cfg.release_plateau
    # the plateau runs at exactly the release joint velocity
    np.testing.assert_allclose(
        np.diff(q[k_p : k_r + 1], axis=0) / th.dt, np.tile(th.release_qvel[0], (k_r - k_p, 1)), atol=1e-9
    )
    # smooth: no control step moves a joint further than the release speed allows
    assert np.abs(np.diff(q, axis=0)).max() <= np.abs(th.release_qvel[0]).max() * th.dt * 1.05
    # J(q_r) qdot_r = [v_b; 0]: the hand point leaves at the launch velocity, the hand not turning
    kin = th._kin[0]
    kin.set_state(env.groups[0].sim.qpos[0].copy())
    hand_pos, R = kin.hand_frame()
    r_hand = R.T @ (kin.data.xpos[th.obj_body] - hand_pos)
    J = kin.jacobian(q[k_r], r_hand)
    np.testing.assert_allclose(J[:3] @ th.release_qvel[0], th.release_vel[0], atol=1e-6)
    np.testing.assert_allclose(J[3:] @ th.release_qvel[0], 0.0, atol=1e-6)
    p_r, R_r = kin.pose(q[k_r], r_hand)
    np.testing.assert_allclose(p_r, th.release_pos[0], atol=2e-4)  # IK of the launch point
    assert R_r[:, 0] @ np.array([0.0, 0.0, 1.0]) > 0.999  # the palm is level at release
    # an underhand arc: upward launch, apex above the target, flight in the configured range
    assert th.release_vel[0, 2] > 0
    lo, hi = th.cfg.flight_time
    assert lo <= th.flight_time[0] <= hi


def test_variability_is_seeded(env):
    a, b, c = plan(env, 1, rehearsals=0), plan(env, 1, rehearsals=0), plan(env, 2, rehearsals=0)
    np.testing.assert_array_equal(a.q_plan, b.q_plan)
    assert a.release_step[0] != c.release_step[0] or not np.allclose(a.release_vel, c.release_vel)
    fixed = dict(
        rehearsals=0,
        reaction_delay=(0.2, 0.2),
        windup_duration=(0.5, 0.5),
        swing_duration=(0.2, 0.2),
        flight_time=(0.33, 0.33),
        amplitude=(1.0, 1.0),
    )
    np.testing.assert_array_equal(plan(env, 1, **fixed).q_plan, plan(env, 2, **fixed).q_plan)


def test_a_rehearsed_throw_passes_through_the_target_as_rehearsed(env):
    obs = env.reset(seed=0)
    th = ScriptedThrower(env, ScriptedThrowerConfig(), seed=0)
    p_obj, v_obj, hit = [], [], []
    end = None
    for k in range(env.max_episode_length - 1):
        action = th.act()
        if end is None:
            end = th.release_step[0] + int(np.ceil(th.flight_time[0] / th.dt)) + 8
        state = env.state()[0]
        p_obj.append(state[env.layout.state["p_obj"]].copy())
        v_obj.append(state[env.layout.state["v_obj"]].copy())
        hit.append(bool(env.hit[0]))
        obs, _, term, trunc, info = env.step({"thrower": action, "catcher": env.hold_action()["catcher"]})
        assert not info["done"][0], {k: v for k, v in info["failures"].items() if v}
        if k >= end:
            break
    ep = Episode(
        0,
        "cube",
        env.target[0].copy(),
        {},
        np.array(p_obj),
        np.array(v_obj),
        np.array(hit),
        np.zeros((len(p_obj), 3)),
        False,
        "",
    )
    closest, aimed = throw_distances(ep, env.physics_dt)
    assert aimed < 0.05 and closest < 0.05
    # The env reproduces the rehearsal (randomisation off, the same controls): the same distance.
    assert aimed == pytest.approx(th.rehearsed_miss[0], abs=1e-3)
    assert 1 <= th.rehearsal_count[0] <= th.cfg.rehearsals


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="flight_time"):
        ScriptedThrowerConfig(flight_time=(0.4, 0.3))
    with pytest.raises(ValueError, match="joint_cost"):
        ScriptedThrowerConfig(joint_cost=(1.0,) * 6)
    with pytest.raises(ValueError, match="brake_time"):
        ScriptedThrowerConfig(brake_time=0.0)
    with pytest.raises(ValueError, match="followthrough_travel"):
        ScriptedThrowerConfig(followthrough_travel=1.5)


def test_action_noise_disturbs_the_executed_action_only_before_the_plateau(env):
    env.reset(seed=0)
    th = ScriptedThrower(env, ScriptedThrowerConfig(rehearsals=0, action_noise=0.01), seed=0)
    executed = th.act()
    diff = executed[0, :7] - th.label[0, :7]
    np.testing.assert_allclose(diff, np.clip(th.label[0, :7] + th.noise[0, 0], -1, 1) - th.label[0, :7])
    assert np.abs(diff).max() > 0
    np.testing.assert_array_equal(executed[0, 7:], th.label[0, 7:])  # the hand is not disturbed
    k = np.array([th.plateau_step[0]])
    clean = th.command(np.array([0]), k, th.q_plan[0, k])
    np.testing.assert_array_equal(th.perturb(np.array([0]), k, clean), clean)


def test_observed_q_feeds_the_observed_arm_angles_into_the_feedback():
    noisy = make_env("cube", 2, randomize=True, num_threads=1, seed=0)
    actions = {}
    for observed in (False, True):
        noisy.reset(seed=0)
        th = ScriptedThrower(noisy, ScriptedThrowerConfig(rehearsals=0, observed_q=observed), seed=0)
        actions[observed] = th.act()
        seen = noisy.layout.obs["thrower"].read(noisy.last_obs["thrower"], "q")[:, :7]
        state = noisy.gather("qpos")[:, th.arm_qpos]
        assert np.abs(seen - state).max() > 1e-3  # the observation noise
        # The same plan step and plan: the first step's command from the angles it was given.
        k = th.step_index
        expect = th.command(np.arange(2), k, seen if observed else state)
        np.testing.assert_array_equal(actions[observed], expect)
    # Feedback gain x noise: the arm commands differ, the hand's do not.
    assert np.abs(actions[True][:, :7] - actions[False][:, :7]).max() > 1e-3
    np.testing.assert_array_equal(actions[True][:, 7:], actions[False][:, 7:])
