"""Named layouts: every part read by name is the quantity it names, for any history length."""

import numpy as np
import pytest
import torch

from dydex.demos.episodes import EpisodeTracker
from dydex.envs import EnvConfig, HandoverEnv, RandomizationConfig
from dydex.envs.layout import DEFAULT_LAYOUT, Layout, make_layout


def _env(history: int, **kw) -> HandoverEnv:
    cfg = EnvConfig(num_envs=3, objects="cube,sphere", history=history, num_threads=1, **kw)
    return HandoverEnv(cfg, seed=1)


def test_default_layout_keeps_the_paper_offsets():
    # The committed checkpoints were trained on these offsets: they must not move.
    lay = DEFAULT_LAYOUT
    assert (lay.obs["thrower"].dim, lay.obs["catcher"].dim, lay.state.dim, lay.human.dim) == (24, 64, 120, 19)
    assert lay.state["p_obj"] == slice(114, 117) and lay.state["v_obj"] == slice(117, 120)
    assert lay.state["thrower.q"] == slice(0, 13) and lay.state["thrower.p_target"] == slice(13, 16)
    assert lay.state["catcher"] == slice(24, 88) and lay.state["catcher.tau_f"] == slice(40, 88)
    assert lay.state["qdot_thrower"] == slice(88, 101) and lay.state["qdot_catcher"] == slice(101, 114)
    assert lay.obs["catcher"]["tau_f"] == slice(16, 64) and lay.obs["thrower"]["f"] == slice(16, 24)
    assert lay.action["thrower"]["arm"] == slice(0, 7) and lay.action["thrower"]["hand"] == slice(7, 13)
    assert lay.joint_action["catcher"] == slice(13, 26) and lay.joint_obs.dim == 88
    state = torch.arange(120.0).reshape(1, 120)
    expected = torch.cat([state[:, :16], state[:, 114:117]], dim=-1)
    assert torch.equal(lay.human_obs(state), expected)
    assert np.array_equal(lay.human_obs(state.numpy()), expected.numpy())


def test_layout_parts_and_errors():
    inner = Layout([("a", 2), ("b", 3)])
    outer = Layout([("x", 1), ("in", inner), ("y", 4)])
    assert outer.dim == 10 and outer["in.b"] == slice(3, 6) and outer["y"] == slice(6, 10)
    x = np.arange(10.0)
    assert np.array_equal(outer.join({"x": x[:1], "in": x[1:6], "y": x[6:]}), x)
    assert outer.spans()["in.a"] == (1, 3)
    with pytest.raises(KeyError, match="no part 'z'"):
        outer["z"]
    with pytest.raises(ValueError, match="unique"):
        Layout([("a", 1), ("a", 2)])
    assert make_layout(history=8) != DEFAULT_LAYOUT


@pytest.mark.parametrize("history", [8, 4])
def test_p_obj_through_the_layout_is_the_simulated_object_position(history):
    env = _env(history, randomization=RandomizationConfig(enabled=False))
    lay = env.layout
    assert lay.obs["catcher"].size("tau_f") == 8 * history
    assert env.state_space.shape == (lay.state.dim,) and lay.state.dim == 120 + 8 * (history - 6)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    tracker = EpisodeTracker(env)
    for _ in range(20):
        state = env.state()
        np.testing.assert_array_equal(lay.state.read(state, "p_obj"), env.object_pos)
        np.testing.assert_array_equal(lay.state.read(state, "v_obj"), env.object_vel)
        np.testing.assert_array_equal(lay.state.read(state, "qdot_catcher"), env.joint_vel("catcher"))
        # The observation parts, noise off: q and p_target are the true ones.
        obs = env.last_obs
        np.testing.assert_array_equal(lay.obs["thrower"].read(obs["thrower"], "q"), env.joint_pos("thrower"))
        np.testing.assert_array_equal(lay.obs["catcher"].read(obs["catcher"], "p_target"), env.target)
        np.testing.assert_array_equal(
            lay.obs["catcher"].read(obs["catcher"], "tau_f"), env.history.reshape(3, -1)
        )
        o_star = lay.human_obs(torch.as_tensor(state))
        np.testing.assert_array_equal(o_star[:, 16:].numpy(), env.object_pos)
        np.testing.assert_array_equal(o_star[:, :13].numpy(), env.joint_pos("thrower"))
        tracker.add_frame({})
        actions = {a: rng.uniform(-0.2, 0.2, (3, 13)) for a in env.possible_agents}
        _, _, _, _, info = env.step(actions)
        tracker.after_step(info)
    # The episode tracker (demos, eval paths) reads p_obj through the same layout.
    np.testing.assert_array_equal(tracker._buffers[0]["p_obj"][-1], env.object_pos[0])
    env.close()


def test_privileged_observations_replace_the_feature_part_for_any_history():
    env = _env(4, feature_source="none")
    env.reset(seed=0)
    own, privileged = env.last_obs, env.privileged_observations()
    for a in env.possible_agents:
        f = env.layout.features(a)
        keep = np.ones(env.layout.obs[a].dim, bool)
        keep[f] = False
        np.testing.assert_array_equal(privileged[a][:, keep], own[a][:, keep])
        np.testing.assert_allclose(
            privileged[a][:, f] - own[a][:, f], env.geometric_history.reshape(3, -1)[:, : f.stop - f.start]
        )
    env.close()
