"""The agents' past joint angles (`EnvConfig.thrower_history`, `catcher_history`): each frame is the q
the agent observed."""

import numpy as np
import pytest

from dydex.envs import EnvConfig, HandoverEnv
from dydex.envs.layout import DEFAULT_LAYOUT, make_layout


def _env(frames: int, agent: str = "thrower", **kw) -> HandoverEnv:
    kw[f"{agent}_history"] = frames
    cfg = EnvConfig(num_envs=3, objects="cube,sphere", num_threads=1, **kw)
    return HandoverEnv(cfg, seed=3)


def _random_actions(env: HandoverEnv, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {a: rng.uniform(-0.3, 0.3, (env.num_envs, env.layout.action[a].dim)) for a in env.possible_agents}


def test_layout_appends_q_prev_and_keeps_the_paper_layout_by_default():
    assert "q_prev" not in DEFAULT_LAYOUT.obs["thrower"]
    lay = make_layout(thrower_history=4)
    assert lay.obs["thrower"].dim == 24 + 3 * 13 and lay.obs["thrower"]["q_prev"] == slice(24, 63)
    assert lay.state.dim == 120 + 39 and lay.state["thrower.q_prev"] == slice(24, 63)
    assert lay.obs["catcher"] == DEFAULT_LAYOUT.obs["catcher"]
    assert lay.state.read(np.arange(lay.state.dim), "p_obj").tolist() == [153, 154, 155]
    both = make_layout(thrower_history=4, catcher_history=2)
    assert both.obs["catcher"].dim == DEFAULT_LAYOUT.obs["catcher"].dim + 13
    assert both.obs["catcher"]["q_prev"] == slice(DEFAULT_LAYOUT.obs["catcher"].dim, both.obs["catcher"].dim)
    assert both.state["catcher.q_prev"].stop - both.state["catcher.q_prev"].start == 13
    assert both.state.read(np.arange(both.state.dim), "p_obj").tolist() == [166, 167, 168]
    for name in ("thrower_history", "catcher_history"):
        for bad in (0, 17):
            with pytest.raises(ValueError, match=rf"EnvConfig.{name} must be in \[1, 16\]"):
                EnvConfig(**{name: bad})


@pytest.mark.parametrize("agent", ["thrower", "catcher"])
def test_each_frame_is_the_q_observed_on_that_step_with_its_noise(agent):
    env = _env(3, agent, episode_length_s=0.1)  # 6 control steps: resets inside the run
    lay = env.layout.obs[agent]
    other = "catcher" if agent == "thrower" else "thrower"
    assert "q_prev" not in env.layout.obs[other]
    obs = env.reset(seed=4)
    q0 = lay.read(obs[agent], "q")
    np.testing.assert_array_equal(lay.read(obs[agent], "q_prev"), np.tile(q0, 2))
    seen = [q0.copy(), q0.copy()]  # newest first
    rng = np.random.default_rng(0)
    resets = 0
    for _ in range(14):
        obs, _, _, _, info = env.step(_random_actions(env, rng))
        prev = np.concatenate(seen[:2], axis=1)
        q = lay.read(obs[agent], "q")
        done = info["done"]
        if done.any():
            resets += 1
            np.testing.assert_array_equal(info["final_obs"][agent][done, lay["q_prev"]], prev[done])
            np.testing.assert_array_equal(
                info["final_state"][done][:, env.layout.state[agent]], info["final_obs"][agent][done]
            )
        expect = np.where(done[:, None], np.tile(q, 2), prev)
        np.testing.assert_array_equal(lay.read(obs[agent], "q_prev"), expect)
        np.testing.assert_array_equal(env.state()[:, env.layout.state[agent]], obs[agent])
        # The observation noise is on: the frames are the noisy readings, not the simulation's q.
        assert not np.allclose(q, env.joint_pos(agent), atol=1e-3)
        seen = [q.copy(), np.where(done[:, None], q, seen[0])]
    assert resets == 2


def test_a_bare_array_restores_the_throwers_history():
    # An env state written when only the thrower could have frames of q holds them as one array.
    env = _env(3)
    env.reset(seed=1)
    frames = np.random.default_rng(2).normal(size=env.joint_history.agents["thrower"].frames.shape)
    env.joint_history.load_state_dict(frames)
    np.testing.assert_array_equal(env.joint_history.agents["thrower"].frames, frames)
