"""The `rgb` feature source inside HandoverEnv: shapes, the catcher history, visibility, noise."""

import dataclasses

import numpy as np
import pytest
import torch

from dydex.envs import EnvConfig, HandoverEnv, RandomizationConfig
from dydex.envs import features as feature_registry
from dydex.vision import RGBFeatures, rgb_source_factory
from dydex.vision.camera import add_background_noise
from dydex.vision.encoder import EncoderConfig, VisionEncoder

RES = 32


@pytest.fixture
def env(monkeypatch):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    tiny = VisionEncoder(EncoderConfig(channels=(8, 8, 16), hidden=16))
    monkeypatch.setitem(feature_registry._FACTORIES, "rgb", rgb_source_factory(tiny, RES))
    cfg = EnvConfig(
        num_envs=3,
        objects="cube,sphere",
        num_threads=1,
        feature_source="rgb",
        randomization=RandomizationConfig(enabled=False),
    )
    env = HandoverEnv(cfg, seed=0)
    yield env
    env.feature_source.close()


def fresh_features(env):
    """What the source gives for the env's current state, all envs."""
    return env.feature_source(env)


def test_rgb_source_shape_and_history_across_steps_and_resets(env):
    assert isinstance(env.feature_source, RGBFeatures)
    obs = env.reset(seed=0)
    f0 = fresh_features(env)
    assert f0.shape == (3, 8) and f0.dtype == np.float64
    np.testing.assert_array_equal(env.history, np.repeat(f0[:, None], 6, axis=1))  # filled at reset
    np.testing.assert_array_equal(obs["thrower"][:, -8:], f0)
    hold = env.hold_action()
    frames = [f0]
    for _ in range(3):
        obs, *_ = env.step(hold)
        frames.append(fresh_features(env))
        assert not np.array_equal(frames[-1], frames[-2])  # the arms settle: the image changes
    expected = np.stack(frames[::-1] + [f0, f0], axis=1)  # f_t, f_{t-1}, ..., padded with f_0
    np.testing.assert_array_equal(env.history, expected)
    np.testing.assert_array_equal(obs["catcher"][:, -48:], expected.reshape(3, -1))

    # Drop env 1's object through the floor: it fails on the next step and restarts its history.
    g = env.groups[env.object_index[1]]
    local = int(np.flatnonzero(g.env_ids == 1)[0])
    adr = g.scene.model.jnt_qposadr[g.scene.model.joint(g.scene.object_joint).id]
    g.sim.qpos[local, adr + 2] = 0.0
    g.sim.forward([local])
    _, _, term, _, info = env.step(hold)
    assert term["catcher"].tolist() == [False, True, False]
    now = fresh_features(env)
    # The reset env's frame was encoded alone, the others in a batch of 3: equal up to float
    # rounding of the batched convolutions.
    np.testing.assert_allclose(env.history[1], np.repeat(now[1][None], 6, axis=0), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(env.history[[0, 2], 0], now[[0, 2]])
    np.testing.assert_array_equal(env.history[[0, 2], 1:], expected[[0, 2], :-1])


def test_visibility_comes_from_the_mask(env):
    env.reset(seed=0)
    assert env.feature_source.visible.tolist() == [True, True, True]  # in the thrower's palm
    g = env.groups[env.object_index[2]]
    local = int(np.flatnonzero(g.env_ids == 2)[0])
    adr = g.scene.model.jnt_qposadr[g.scene.model.joint(g.scene.object_joint).id]
    g.sim.qpos[local, adr : adr + 3] = [-1.0, 0.0, 1.6]  # behind the head
    g.sim.forward([local])
    f = env.feature_source(env, np.array([2, 0]))
    assert f.shape == (2, 8)
    assert env.feature_source.visible.tolist() == [True, True, False]


def test_background_noise_spares_the_object():
    rng = np.random.default_rng(0)
    rgb = np.full((3, 8, 8, 3), 100, dtype=np.uint8)
    mask = np.zeros((3, 8, 8), dtype=bool)
    mask[:, 2:4, 2:4] = True
    out = add_background_noise(rgb.copy(), mask, np.array([True, False, True]), 1.0, rng)
    assert np.array_equal(out[1], rgb[1])  # not flagged
    assert np.array_equal(out[0][mask[0]], rgb[0][mask[0]])  # object pixels untouched
    background = out[[0, 2]][~mask[[0, 2]]]
    # N(0, 1) on [0, 1] intensities from 100/255: about 35 % clip to 0 and 27 % to 255.
    assert 0.25 < (background == 0).mean() < 0.45 and 0.17 < (background == 255).mean() < 0.37


def test_env_draws_background_noise_into_rgb_frames(monkeypatch):
    monkeypatch.setitem(
        feature_registry._FACTORIES,
        "rgb",
        rgb_source_factory(VisionEncoder(EncoderConfig(channels=(8, 8))), RES),
    )
    dr = dataclasses.replace(RandomizationConfig(), background_prob=1.0)
    env = HandoverEnv(
        EnvConfig(num_envs=1, objects="cube", num_threads=1, feature_source="rgb", randomization=dr)
    )
    env.reset(seed=1)
    images = env.feature_source.last_images
    assert ((images == 0) | (images == 255)).mean() > 0.4
    env.feature_source.close()
