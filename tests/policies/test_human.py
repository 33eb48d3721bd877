"""The human policy pi*: BC lowers the loss, sigma from held-out residuals, checkpoint round trip."""

import json

import numpy as np
import pytest
import torch

from dydex.demos.dataset import LOW_DIM, DemoWriter, o_star
from dydex.policies.human import (
    ACTION_DIM,
    OBS_DIM,
    BCTrainConfig,
    HumanPolicy,
    HumanPolicyConfig,
    load_human_policy,
    split_episodes,
    train_bc,
)


@pytest.fixture(scope="module")
def tiny_demos(tmp_path_factory):
    """10 episodes of 30 steps whose action is a smooth function of o* plus a little noise."""
    path = tmp_path_factory.mktemp("bc") / "tiny.h5"
    rng = np.random.default_rng(0)
    W = np.eye(OBS_DIM, ACTION_DIM) + rng.normal(size=(OBS_DIM, ACTION_DIM)) * 0.1
    with DemoWriter.create(path, {}, image_size=None) as w:
        for e in range(10):
            buf = w.new_episode()
            for _ in range(30):
                frame = {k: rng.uniform(-1, 1, n) for k, n in LOW_DIM.items()}
                x = o_star(frame["q_throw"], frame["p_target"], frame["p_obj"])
                frame["action"] = 0.8 * np.tanh(x @ W) + rng.normal(0, 0.01, ACTION_DIM)
                buf.add_frame(frame)
            w.save_episode(buf, object="cube", source="scripted", seed=e, outcome="hit")
    return path


def test_bc_loss_decreases_and_sigma_is_the_held_out_residual(tiny_demos, tmp_path):
    torch.set_num_threads(1)
    cfg = BCTrainConfig(data=tiny_demos, out=tmp_path / "bc", epochs=40, batch_size=64, lr=5e-3, log_every=20)
    path = train_bc(cfg)
    resolved = json.loads((tmp_path / "bc" / "config.json").read_text())
    losses = np.genfromtxt(tmp_path / "bc" / "losses.csv", delimiter=",", names=True)
    assert losses["val_mse"][-1] < 0.2 * losses["val_mse"][0]
    assert losses["train_mse"][-1] < 0.2 * losses["train_mse"][0]
    assert resolved["episodes"] == {"train": 9, "val": 1}
    assert resolved["steps"] == {"train": 270, "val": 30, "dropped_rest": 0}
    assert resolved["train"]["lr"] == 5e-3 and resolved["policy"]["hidden"] == [256, 256]

    policy = load_human_policy(path)
    assert isinstance(policy, HumanPolicy)
    # sigma = RMS residual on the held-out episode (floored)
    from dydex.demos.dataset import DemoDataset

    ds = DemoDataset(tiny_demos)
    _, val = split_episodes(10, cfg.val_fraction, cfg.seed)
    sel = np.isin(ds.episode_index, val)
    x = torch.as_tensor(ds.arrays["o_star"][sel])
    y = torch.as_tensor(ds.arrays["action"][sel])
    with torch.no_grad():
        rms = torch.sqrt(((policy(x) - y) ** 2).mean(0))
    torch.testing.assert_close(policy.std, rms.clamp_min(cfg.policy.min_std))
    np.testing.assert_allclose(resolved["std"], policy.std.numpy(), rtol=1e-6)

    dist = policy.distribution(x[:5])
    assert isinstance(dist, torch.distributions.Normal)
    assert dist.mean.shape == (5, ACTION_DIM) and dist.stddev.shape == (5, ACTION_DIM)
    other = torch.distributions.Normal(torch.zeros(5, ACTION_DIM), torch.ones(5, ACTION_DIM))
    assert torch.isfinite(torch.distributions.kl_divergence(dist, other)).all()
    act = policy.act(x[:5].numpy())
    assert act.shape == (5, ACTION_DIM) and np.abs(act).max() <= 1.0


def test_checkpoint_folder_and_errors(tiny_demos, tmp_path):
    with pytest.raises(FileNotFoundError, match="bc train"):
        load_human_policy(tmp_path / "nothing")
    path = train_bc(BCTrainConfig(data=tiny_demos, out=tmp_path / "bc", epochs=1, batch_size=512))
    a, b = load_human_policy(path), load_human_policy(path.parent)
    x = torch.zeros(2, OBS_DIM)
    torch.testing.assert_close(a(x), b(x))
    path.write_bytes(path.read_bytes()[:100])  # truncated: the error names the file
    with pytest.raises(ValueError, match=f"human policy {path} is not a readable torch checkpoint"):
        load_human_policy(path)
    with pytest.raises(ValueError, match="val_fraction"):
        BCTrainConfig(val_fraction=1.0)
    with pytest.raises(ValueError, match="hidden"):
        HumanPolicyConfig(hidden=())
    assert split_episodes(1, 0.1, 0) == ([0], [])


def test_thrower_fn_builds_o_star_from_the_observation_and_the_object_position():
    from types import SimpleNamespace

    from dydex.envs.layout import DEFAULT_LAYOUT
    from dydex.policies.human import human_thrower_fn

    policy = HumanPolicy()
    rng = np.random.default_rng(1)
    obs = {"thrower": rng.normal(size=(3, 24))}  # q_throw 13, p_target 3, f 8
    env = SimpleNamespace(object_pos=rng.normal(size=(3, 3)), layout=DEFAULT_LAYOUT)
    want = policy.act(np.concatenate([obs["thrower"][:, :16], env.object_pos], axis=1))
    np.testing.assert_array_equal(human_thrower_fn(policy)(env, obs), want)
