"""`dydex scale`: a checkpoint's arm commands scaled about a mean, the rest of it kept."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dydex.policies.scaling import ScaleConfig, scale, scale_arm

GEOMETRIC = Path(__file__).parents[2] / "checkpoints" / "mappo_cpu_geometric"


def _state() -> tuple[torch.nn.Sequential, dict]:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.ELU(), torch.nn.Linear(8, 13))
    return net, {f"actor.net.{k}": v.clone() for k, v in net.state_dict().items()}


def test_scale_arm_scales_the_arm_outputs_about_the_mean_and_keeps_the_hand():
    net, state = _state()
    mean = torch.arange(7, dtype=torch.float32) / 10
    scaled = scale_arm(state, slice(0, 7), 1.5, mean)
    x = torch.randn(4, 5)
    before = net(x)
    net.load_state_dict({k[len("actor.net.") :]: v for k, v in scaled.items()})
    after = net(x)
    torch.testing.assert_close(after[:, :7], mean + 1.5 * (before[:, :7] - mean))
    torch.testing.assert_close(after[:, 7:], before[:, 7:])
    _, original = _state()
    for k in state:  # the input state dict is not changed
        torch.testing.assert_close(state[k], original[k], rtol=0, atol=0)


def test_scale_writes_a_checkpoint_that_acts_scaled_and_records_it(tmp_path):
    # The committed geometric pair: a merge, its inner layers packed as their blocks.
    from dydex.envs.handover import HandoverEnv
    from dydex.eval.evaluate import load_agents, run_env_config

    labels = np.zeros((4, 13), np.float32)
    labels[:, :7] = np.array([[0.1], [0.3], [0.2], [0.2]])  # arm mean 0.2
    np.savez(tmp_path / "dataset.npz", catcher_label=labels)
    out = scale(ScaleConfig(checkpoint=GEOMETRIC, about=tmp_path, scale=0.5, out=tmp_path / "s"))
    env = HandoverEnv(run_env_config(GEOMETRIC, num_envs=2))
    env.reset(seed=0)
    obs = torch.as_tensor(env.last_obs["catcher"], dtype=torch.float32)
    a, _ = load_agents(GEOMETRIC, env)
    b, _ = load_agents(out, env)
    with torch.no_grad():
        before, after = a["catcher"].actor(obs), b["catcher"].actor(obs)
        torch.testing.assert_close(after[:, :7], 0.2 + 0.5 * (before[:, :7] - 0.2))
        torch.testing.assert_close(after[:, 7:], before[:, 7:])
        thrower = torch.as_tensor(env.last_obs["thrower"], dtype=torch.float32)
        torch.testing.assert_close(b["thrower"].actor(thrower), a["thrower"].actor(thrower), rtol=0, atol=0)
    packed = [
        k for k in torch.load(out / "checkpoint.pt", weights_only=False)["agents"]["catcher"] if "blocks" in k
    ]
    assert packed  # still written as their blocks
    record = json.loads((out / "config.json").read_text())["scale"]
    assert record["scale"] == 0.5 and record["agent"] == "catcher"
    np.testing.assert_allclose(record["mean"], [0.2] * 7, atol=1e-6)


def test_bad_scale_names_the_field(tmp_path):
    with pytest.raises(ValueError, match=r"ScaleConfig.scale must be in \(0, 2\]"):
        ScaleConfig(scale=0.0)
    with pytest.raises(ValueError, match="ScaleConfig.agent"):
        ScaleConfig(agent="both")
    with pytest.raises(ValueError, match="ScaleConfig.about: no dataset.npz"):
        ScaleConfig(about=tmp_path)
