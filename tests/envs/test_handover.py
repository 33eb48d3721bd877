"""The batched handover env: spaces, determinism, grasp, failures, randomisation, validation."""

import dataclasses

import numpy as np
import pytest

from dydex.envs import features
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import AGENTS, FAILURES, HandoverEnv

NO_DR = RandomizationConfig(enabled=False)


def make(num_envs=2, objects="cube", **kw):
    return HandoverEnv(EnvConfig(num_envs=num_envs, objects=objects, num_threads=1, **kw), seed=0)


@pytest.fixture(scope="module")
def env():
    return make(num_envs=3, randomization=NO_DR)


def random_actions(env, rng):
    return {a: rng.uniform(-1, 1, (env.num_envs, 13)) for a in AGENTS}


def test_spaces_match_arrays(env):
    obs = env.reset(seed=0)
    assert env.observation_spaces["thrower"].shape == (24,)
    assert env.observation_spaces["catcher"].shape == (64,)
    assert env.state_space.shape == (120,)
    for a in AGENTS:
        assert env.action_spaces[a].shape == (13,)
        assert obs[a].shape == (3, *env.observation_spaces[a].shape)
    assert env.state().shape == (3, 120)
    obs, rew, term, trunc, info = env.step(random_actions(env, np.random.default_rng(0)))
    for a in AGENTS:
        assert obs[a].shape == (3, *env.observation_spaces[a].shape)
        assert rew[a].shape == term[a].shape == trunc[a].shape == (3,)
        assert np.all(np.isfinite(obs[a]))
    assert env.max_episode_length == 180  # 3 s at 60 Hz


def test_same_seed_same_rollout():
    def rollout(seed):
        env = make(num_envs=2)
        rng = np.random.default_rng(7)
        out = [env.reset(seed=seed)["catcher"]]
        for _ in range(40):
            obs, rew, *_ = env.step(random_actions(env, rng))
            out += [obs["catcher"], obs["thrower"], rew["thrower"][:, None], env.state()]
        return np.concatenate(out, axis=1)

    a, b, c = rollout(5), rollout(5), rollout(6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("randomization", [NO_DR, RandomizationConfig()], ids=["nominal", "randomized"])
def test_grasp_holds_for_a_full_episode_without_a_throw(randomization):
    env = make(num_envs=9, objects="train", randomization=randomization)
    env.reset(seed=1)
    hold = env.hold_action()
    for _ in range(env.max_episode_length):
        _, _, term, trunc, info = env.step(hold)
        assert not term["thrower"].any(), {k: v for k, v in info["failures"].items() if v}
        # Still in the thrower's palm: its centre within 8 cm of the palm site (measured: at most
        # 6.1 cm for cuboid_b, whose 12 cm length lies over the fingers).
        gap = np.linalg.norm(env.object_pos - env.palm_pos("thrower"), axis=1)
        assert np.all(gap < 0.08)
    assert trunc["thrower"].all()
    # Held by the thrower the whole time: no success (the catcher never got it).
    assert not info["success"].any()


def _only(masks, name):
    return [k for k, v in masks.items() if v.any()] == ([name] if name else [])


def _set_object(env, pos):
    for g in env.groups:
        adr = env.object_indices.qpos
        g.sim.qpos[:, adr : adr + 3] = pos
        g.sim.qvel[:] = 0.0
        g.sim.forward()


def _set_joints(env, values):
    for g in env.groups:
        model = g.scene.model
        for joint, value in values.items():
            g.sim.qpos[:, model.jnt_qposadr[model.joint(joint).id]] = value
        g.sim.forward()


def test_each_failure_triggered_by_its_state_only():
    env = make(num_envs=2, randomization=NO_DR)
    env.reset(seed=0)
    assert set(env.failure_masks()) == set(FAILURES)
    assert _only(env.failure_masks(), None)
    _set_object(env, [0.45, 0.0, 0.05])
    assert _only(env.failure_masks(), "object_fell")
    _set_object(env, [-0.6, 0.0, 1.5])  # behind the head
    assert _only(env.failure_masks(), "out_of_view")

    env.reset(seed=0)
    env.target[:] = env.palm_pos("catcher") + [0.0, 0.0, 0.45]
    assert _only(env.failure_masks(), "catcher_off_target")

    env.reset(seed=0)
    dist = np.linalg.norm(env.palm_pos("catcher") - env.palm_pos("thrower"), axis=1)
    env.cfg = dataclasses.replace(env.cfg, min_palm_distance=float(dist.max()) + 0.01)
    assert _only(env.failure_masks(), "palms_too_close")

    # The catcher's arm hanging across the body: its forearm touches the pelvis.
    env.cfg = dataclasses.replace(env.cfg, min_palm_distance=0.1, max_target_distance=10.0)
    env.reset(seed=0)
    _set_joints(env, {"left_shoulder_pitch": 0.0, "left_shoulder_roll": -0.45, "left_elbow": 0.0})
    assert _only(env.failure_masks(), "unintended_contact")


def test_failure_terminates_and_auto_resets():
    env = make(num_envs=2, randomization=NO_DR)
    env.reset(seed=0)
    _set_object(env, [0.45, 0.0, 0.05])
    obs, _, term, trunc, info = env.step(env.hold_action())
    assert term["catcher"].all() and not trunc["catcher"].any()
    assert info["failures"]["object_fell"] == 2
    # The final observation is the failed state's; the returned one is the fresh episode's.
    assert not np.array_equal(info["final_obs"]["thrower"], obs["thrower"])
    assert np.all(env.episode_length == 0)
    assert np.all(env.object_pos[:, 2] > 1.0)


def test_before_reset_sees_the_terminal_state_and_changes_nothing():
    seen = []
    runs = []
    for hook in (False, True):
        env = make(num_envs=3, randomization=NO_DR)
        env.reset(seed=0)
        if hook:
            env.before_reset = lambda ids, env=env: seen.append((ids.copy(), env.object_pos[ids, 2].copy()))
        _set_object(env, [0.45, 0.0, 0.05])
        obs, _, _, _, info = env.step(env.hold_action())
        assert info["failures"]["object_fell"] == 3
        runs.append((obs, env.object_pos.copy()))
    # Called once with the finished envs, while the object still lies where the episode ended.
    assert len(seen) == 1
    np.testing.assert_array_equal(seen[0][0], [0, 1, 2])
    assert np.all(seen[0][1] < 0.1)
    # The reset after it is the one without the hook, bit for bit.
    for a in runs[0][0]:
        np.testing.assert_array_equal(runs[0][0][a], runs[1][0][a])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert np.all(runs[1][1][:, 2] > 1.0)


def test_time_out_truncates_with_terminal_observation():
    env = make(num_envs=1, randomization=NO_DR, episode_length_s=0.1)
    env.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, _ = env.step(env.hold_action())
        assert not trunc["thrower"].any()
    _, _, term, trunc, info = env.step(env.hold_action())
    assert trunc["thrower"].all() and not term["thrower"].any()
    assert "final_obs" in info


def test_randomized_parameters_stay_in_range():
    cfg = RandomizationConfig()
    env = make(num_envs=8, randomization=cfg)
    env.reset(seed=3)
    g = env.groups[0]
    model = g.scene.model
    obj_body, obj_geom = model.body("object").id, model.geom("object_geom").id
    mass = g.sim.expanded("body_mass")[:, obj_body]
    assert np.all((mass >= 0.3) & (mass <= 0.5)) and np.unique(mass).size == 8
    rgba = g.sim.expanded("geom_rgba")[:, obj_geom]
    assert np.all((rgba[:, :3] >= 0) & (rgba[:, :3] <= 1))
    act = model.actuator("right_index").id
    kp = g.sim.expanded("actuator_gainprm")[:, act, 0] / model.actuator_gainprm[act, 0]
    assert np.all((kp >= 0.75) & (kp <= 1.5))
    act = model.actuator("left_elbow").id
    kv = g.sim.expanded("actuator_gainprm")[:, act, 0] / model.actuator_gainprm[act, 0]
    assert np.all((kv >= 0.75) & (kv <= 1.5))
    friction = g.sim.expanded("geom_friction")[:, obj_geom, 0] - model.geom_friction[obj_geom, 0]
    assert np.all(np.abs(friction) <= 0.04)
    assert np.all(np.abs(env.obs_bias["catcher"]) < 0.01)
    # Each term switches off on its own.
    env = make(num_envs=2, randomization=dataclasses.replace(cfg, object_mass=False))
    env.reset(seed=3)
    assert env.groups[0].sim.expanded("body_mass") is None


def test_invalid_config_names_the_field():
    with pytest.raises(ValueError, match="episode_length_s"):
        EnvConfig(episode_length_s=-1.0)
    with pytest.raises(ValueError, match="feature_source"):
        EnvConfig(feature_source="lidar")
    with pytest.raises(ValueError, match="target_low"):
        EnvConfig(target_low=(0.5, 0.0, 1.0), target_high=(0.4, 0.1, 1.1))
    with pytest.raises(ValueError, match="object_mass_range"):
        RandomizationConfig(object_mass_range=(0.5, 0.3))
    with pytest.raises(ValueError, match="num_envs"):
        EnvConfig(num_envs=0)


def test_bad_actions_get_a_clear_error(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions\['thrower'\] must have shape"):
        env.step({"thrower": np.zeros((3, 12)), "catcher": np.zeros((3, 13))})
    with pytest.raises(ValueError, match="NaN"):
        env.step({"thrower": np.full((3, 13), np.nan), "catcher": np.zeros((3, 13))})
    with pytest.raises(KeyError, match=r"unknown \['pitcher'\]"):
        env.step({"thrower": np.zeros((3, 13)), "catcher": np.zeros((3, 13)), "pitcher": np.zeros((3, 13))})


def test_catcher_history_shifts_and_resets():
    env = make(num_envs=2, randomization=NO_DR)
    obs = env.reset(seed=0)
    f0 = obs["thrower"][:, 16:24]
    # At reset the history holds the first frame six times.
    assert np.array_equal(obs["catcher"][:, 16:], np.tile(f0, 6))
    rng = np.random.default_rng(0)
    frames = [f0]
    for _ in range(3):
        obs, *_ = env.step(random_actions(env, rng))
        frames.append(obs["thrower"][:, 16:24])
    history = obs["catcher"][:, 16:].reshape(2, 6, 8)
    for lag in range(4):
        assert np.array_equal(history[:, lag], frames[-1 - lag])
    assert np.array_equal(history[:, 4], f0) and np.array_equal(history[:, 5], f0)


def test_feature_sources():
    env = make(num_envs=2, randomization=NO_DR, feature_source="none")
    obs = env.reset(seed=0)
    assert not obs["thrower"][:, 16:].any() and not obs["catcher"][:, 16:].any()
    obs = make(num_envs=2, randomization=NO_DR).reset(seed=0)
    assert obs["thrower"][:, 23].tolist() == [1.0, 1.0]  # the object is in view at the start
    with pytest.raises(ValueError, match="feature_source 'lidar' is not available"):
        features.make_feature_source("lidar", None)


@pytest.mark.parametrize(
    "memory",
    [
        {},
        # What the observations keep of earlier steps travels with the env's state too.
        dict(thrower_history=4, catcher_history=3),  # frames of q (envs.joint_history)
        dict(averaged=("thrower.p_target", "thrower.f", "catcher.p_target"), average_weight=0.25),
        dict(randomization=RandomizationConfig(feature_noise="frame")),  # each frame's own draw
    ],
)
def test_state_dict_round_trip_continues_bit_for_bit(memory):
    env = make(num_envs=3, **memory)
    env.reset(seed=2)
    rng = np.random.default_rng(1)
    for _ in range(20):
        env.step(random_actions(env, rng))
    saved = env.state_dict()
    actions = [random_actions(env, rng) for _ in range(30)]
    ref = [env.step(a)[0] for a in actions]
    other = make(num_envs=3, **memory)
    other.reset(seed=99)
    other.load_state_dict(saved)
    out = [other.step(a)[0] for a in actions]
    for x, y in zip(ref, out, strict=True):
        for a in AGENTS:
            assert np.array_equal(x[a], y[a])


def test_privileged_observations_carry_the_geometric_features():
    cfg = EnvConfig(
        num_envs=4,
        objects="cube,sphere",
        feature_source="none",
        randomization=RandomizationConfig(enabled=False),
    )
    env = HandoverEnv(cfg, seed=0)
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.hold_action())
    own, privileged = env.last_obs, env.privileged_observations()
    exact = env.geometric_features(env)
    assert np.abs(exact).sum() > 0
    np.testing.assert_array_equal(own["thrower"][:, 16:], 0.0)  # the "none" source: f = 0
    np.testing.assert_allclose(privileged["thrower"][:, 16:], exact)
    np.testing.assert_allclose(privileged["catcher"][:, 16:24], exact)  # f_t leads the history
    np.testing.assert_allclose(privileged["catcher"][:, 24:], env.geometric_history[:, 1:].reshape(4, -1))
    for a in AGENTS:  # proprioception and p_target are the agent's own
        np.testing.assert_array_equal(privileged[a][:, :16], own[a][:, :16])
    geometric = HandoverEnv(dataclasses.replace(cfg, feature_source="geometric"), seed=0)
    geometric.reset(seed=0)
    assert geometric.geometric_history is None
    np.testing.assert_array_equal(
        geometric.privileged_observations()["catcher"], geometric.last_obs["catcher"]
    )


def test_catch_start_puts_the_object_at_rest_in_the_catchers_palm():
    cfg = EnvConfig(
        num_envs=4,
        objects="cube,cylinder",
        catch_start_prob=1.0,
        randomization=RandomizationConfig(enabled=False),
    )
    env = HandoverEnv(cfg, seed=0)
    env.reset(seed=0)
    assert env.catch_start.all()
    to_catcher = np.linalg.norm(env.object_pos - env.palm_pos("catcher"), axis=1)
    to_thrower = np.linalg.norm(env.object_pos - env.palm_pos("thrower"), axis=1)
    assert (to_catcher < 0.08).all() and (to_thrower > 0.2).all()
    _, _, _, _, info = env.step(env.hold_action())
    assert info["catch_start"].all() and info["contact"]["catcher"].all()
    assert not info["contact"]["thrower"].any()
    off = HandoverEnv(dataclasses.replace(cfg, catch_start_prob=0.0), seed=0)
    off.reset(seed=0)
    assert not off.catch_start.any()
    assert (np.linalg.norm(off.object_pos - off.palm_pos("thrower"), axis=1) < 0.08).all()
    with pytest.raises(ValueError, match=r"EnvConfig.catch_start_prob must be in \[0, 1\]"):
        EnvConfig(catch_start_prob=1.5)


def test_action_filter_low_passes_the_arm_targets_only():
    env = make(num_envs=2, randomization=NO_DR, action_filter=(1.0, 0.5))
    env.reset(seed=0)
    idx = env.indices["catcher"]
    hi = idx.ctrl_hi[idx.arm]
    action = {a: np.zeros((2, 13)) for a in AGENTS}
    action["catcher"][:, :7] = 0.8
    action["catcher"][:, 7:] = 0.4
    expected_hand = idx.ctrl_lo[idx.hand] + 1.4 * 0.5 * (idx.ctrl_hi[idx.hand] - idx.ctrl_lo[idx.hand])
    for cmd in (0.4, 0.6):  # 0.5 * 0.8, then 0.5 * 0.8 + 0.5 * 0.4
        ctrl = env.actions_to_ctrl(action)
        np.testing.assert_allclose(ctrl[:, idx.actuators[idx.arm]], np.tile(cmd * hi, (2, 1)))
        np.testing.assert_allclose(ctrl[:, idx.actuators[idx.hand]], np.tile(expected_hand, (2, 1)))
    env._reset_idx(np.array([1]))
    np.testing.assert_allclose(env.arm_command["catcher"][1], 0.0)
    np.testing.assert_allclose(env.arm_command["catcher"][0], 0.6)
    thrower = env.indices["thrower"]
    action["thrower"][:, :7] = -0.5  # the thrower's weight is 1: its targets pass unfiltered
    ctrl = env.actions_to_ctrl(action)
    np.testing.assert_allclose(
        ctrl[:, thrower.actuators[thrower.arm]], np.tile(-0.5 * thrower.ctrl_hi[thrower.arm], (2, 1))
    )
    plain = make(num_envs=2, randomization=NO_DR)
    plain.reset(seed=0)
    for _ in range(2):
        ctrl = plain.actions_to_ctrl(action)
        np.testing.assert_allclose(ctrl[:, idx.actuators[idx.arm]], np.tile(0.8 * hi, (2, 1)))
    with pytest.raises(
        ValueError, match=r"EnvConfig.action_filter must be two weights \(thrower, catcher\) in \(0, 1\]"
    ):
        EnvConfig(action_filter=(1.0, 0.0))
