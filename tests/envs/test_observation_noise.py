"""The observation noise and the history of f (`RandomizationConfig.feature_noise`)."""

import numpy as np
import pytest

from dydex.envs import EnvConfig, HandoverEnv
from dydex.envs.config import RandomizationConfig


def _env(mode: str) -> HandoverEnv:
    rand = RandomizationConfig(feature_noise=mode)
    cfg = EnvConfig(num_envs=4, objects="cube,sphere", num_threads=1, randomization=rand)
    return HandoverEnv(cfg, seed=2)


def _feature_noise(env: HandoverEnv, obs: dict) -> tuple[np.ndarray, np.ndarray]:
    """The noise on the thrower's f and on each frame of the catcher's tau_f (the bias taken out)."""
    n, h, d = env.history.shape
    lay = env.layout
    f = lay.obs["thrower"].read(obs["thrower"] - env.obs_bias["thrower"], "f") - env.history[:, 0]
    tau = lay.obs["catcher"].read(obs["catcher"] - env.obs_bias["catcher"], "tau_f") - env.history.reshape(
        n, -1
    )
    return f, tau.reshape(n, h, d)


def _steps(env: HandoverEnv, count: int):
    rng = np.random.default_rng(0)
    for _ in range(count):
        actions = {
            a: rng.uniform(-0.2, 0.2, (env.num_envs, env.layout.action[a].dim)) for a in env.possible_agents
        }
        obs, *_, info = env.step(actions)
        assert not info["done"].any()
        yield obs


def test_frame_noise_is_drawn_once_per_frame_and_ages_with_it():
    env = _env("frame")
    f, tau = _feature_noise(env, env.reset(seed=3))
    # A fresh history is copies of one frame, with one draw.
    np.testing.assert_allclose(tau, np.broadcast_to(tau[:, :1], tau.shape), atol=1e-12)
    np.testing.assert_allclose(f, tau[:, 0], atol=1e-12)
    draws = [tau[:, 0]]
    for obs in _steps(env, 8):
        f, new = _feature_noise(env, obs)
        np.testing.assert_allclose(new[:, 1:], tau[:, :-1], atol=1e-12)  # each frame keeps its draw
        np.testing.assert_allclose(f, new[:, 0], atol=1e-12)  # the thrower's f_t is the catcher's
        tau = new
        draws.append(new[:, 0])
    std = np.std(np.concatenate(draws))
    assert 0.017 < std < 0.023  # N(0, obs_noise_std = 0.02)


def test_step_noise_redraws_every_frame_on_every_step():
    env = _env("step")
    env.reset(seed=3)
    tau = None
    for obs in _steps(env, 3):
        f, new = _feature_noise(env, obs)
        if tau is not None:
            assert np.abs(new[:, 1:] - tau[:, :-1]).min() > 0
        assert np.abs(f - new[:, 0]).min() > 0
        tau = new


def test_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="RandomizationConfig.feature_noise must be 'step' or 'frame'"):
        RandomizationConfig(feature_noise="pixel")
