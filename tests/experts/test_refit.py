"""`dydex experts refit`: a checkpoint's agents fit again on the union of DAgger runs' datasets."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dydex.demos.scripted import ScriptedThrowerConfig
from dydex.eval.evaluate import load_agents
from dydex.experts.distill import ExpertDistillConfig, ExpertDistiller, distill_experts
from dydex.experts.refit import RefitConfig, Refitter, refit

SMALL = dict(num_envs=2, steps_per_round=12, epochs=2, minibatch_size=8)


def _distill(out, seed):
    cfg = ExpertDistillConfig(
        out=out,
        objects="cube,sphere",
        rounds=1,
        seed=seed,
        thrower=ScriptedThrowerConfig(rehearsals=1),
        **SMALL,
    )
    return distill_experts(cfg)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("refit")
    return _distill(root / "a", 0), _distill(root / "b", 1)


def _catcher_mse(checkpoint, obs: np.ndarray, label: np.ndarray, env) -> float:
    agents, _ = load_agents(checkpoint, env)
    with torch.no_grad():
        pred = agents["catcher"].actor(torch.as_tensor(obs))
    return float(torch.mean((pred - torch.as_tensor(label)) ** 2))


def test_refit_fits_the_catcher_on_the_union_and_keeps_the_thrower(runs, tmp_path):
    a, b = runs
    out = refit(
        RefitConfig(datasets=(a, b / "dataset.npz"), init_from=a, out=tmp_path / "r", epochs=20, lr=1e-3)
    )
    start, fitted = (torch.load(p / "checkpoint.pt", weights_only=False)["agents"] for p in (a, out))
    for k, v in start["thrower"].items():
        torch.testing.assert_close(fitted["thrower"][k], v, rtol=0, atol=0)
    for k in ("actor.obs_norm.mean", "actor.obs_norm.var", "actor.log_std"):
        torch.testing.assert_close(fitted["catcher"][k], start["catcher"][k], rtol=0, atol=0)
    assert not torch.equal(fitted["catcher"]["actor.net.0.weight"], start["catcher"]["actor.net.0.weight"])
    da, db = np.load(a / "dataset.npz"), np.load(b / "dataset.npz")
    obs = np.concatenate([da["catcher_obs"], db["catcher_obs"]])
    label = np.concatenate([da["catcher_label"], db["catcher_label"]])
    config = json.loads((out / "config.json").read_text())
    assert config["refit"]["samples"] == len(obs) == 48  # two runs x 12 steps x 2 envs
    env = ExpertDistiller(
        ExpertDistillConfig(out=tmp_path / "probe", objects="cube,sphere", rounds=1, **SMALL)
    ).env
    after = _catcher_mse(out, obs, label, env)
    np.testing.assert_allclose(config["refit"]["catcher_mse_final"], after, rtol=1e-5)
    assert after < _catcher_mse(a, obs, label, env)


def test_refit_is_deterministic_and_the_union_is_in_order(runs, tmp_path):
    a, b = runs
    cfg = dict(datasets=(a, b), init_from=a, epochs=2, seed=3)
    one = refit(RefitConfig(out=tmp_path / "one", **cfg))
    two = refit(RefitConfig(out=tmp_path / "two", **cfg))
    x, y = (torch.load(p / "checkpoint.pt", weights_only=False)["agents"]["catcher"] for p in (one, two))
    assert all(torch.equal(x[k], y[k]) for k in x)
    r = Refitter(RefitConfig(out=tmp_path / "three", **cfg))
    np.testing.assert_array_equal(r.data["catcher_obs"][0][:24], np.load(a / "dataset.npz")["catcher_obs"])
    assert r.data["thrower_obs"] == []  # only the agents fit are loaded


def test_refit_refuses_bad_input_by_name(runs, tmp_path):
    a, _ = runs
    with pytest.raises(ValueError, match="RefitConfig.datasets"):
        RefitConfig(datasets=(), init_from=a)
    with pytest.raises(ValueError, match="RefitConfig.lr"):
        RefitConfig(datasets=(a,), init_from=a, lr=1e-4, lr_final=1e-3)
    with pytest.raises(ValueError, match="RefitConfig.agents"):
        RefitConfig(datasets=(a,), init_from=a, agents=("juggler",))
    with pytest.raises(FileNotFoundError, match="no dataset.npz"):
        Refitter(RefitConfig(datasets=(tmp_path / "none",), init_from=a, out=tmp_path / "x"))
    data = dict(np.load(a / "dataset.npz"))
    data["catcher_obs"] = data["catcher_obs"][:, :10]
    np.savez(tmp_path / "narrow.npz", **data)
    with pytest.raises(ValueError, match="observations of size"):
        Refitter(RefitConfig(datasets=(tmp_path / "narrow.npz",), init_from=a, out=tmp_path / "y"))
    data = dict(np.load(a / "dataset.npz"))
    data["catcher_label"] = data["catcher_label"][:, :7]
    np.savez(tmp_path / "short.npz", **data)
    with pytest.raises(ValueError, match="labels of shape"):
        Refitter(RefitConfig(datasets=(tmp_path / "short.npz",), init_from=a, out=tmp_path / "z"))


def test_refit_with_hidden_starts_fresh_networks_that_read_as_the_start(runs, tmp_path):
    a, b = runs
    out = refit(RefitConfig(datasets=(a, b), init_from=a, out=tmp_path / "w", epochs=2, hidden=(32, 32, 16)))
    start, fitted = (torch.load(p / "checkpoint.pt", weights_only=False)["agents"] for p in (a, out))
    assert fitted["catcher"]["actor.net.0.weight"].shape == (32, 64)
    assert fitted["catcher"]["actor.net.6.weight"].shape == (13, 16)
    assert fitted["thrower"]["actor.net.0.weight"].shape == (256, 63)  # kept, the start's width
    for k in ("actor.obs_norm.mean", "actor.obs_norm.var", "actor.log_std", "critic.state_norm.mean"):
        torch.testing.assert_close(fitted["catcher"][k], start["catcher"][k], rtol=0, atol=0)
    config = json.loads((out / "config.json").read_text())
    assert config["algo"]["agent_hidden"] == {"catcher": [32, 32, 16]}
    env = ExpertDistiller(
        ExpertDistillConfig(out=tmp_path / "probe", objects="cube,sphere", rounds=1, **SMALL)
    ).env
    agents, _ = load_agents(out, env)
    obs = torch.as_tensor(np.load(a / "dataset.npz")["catcher_obs"])
    assert torch.isfinite(agents["catcher"].actor(obs)).all()
    with pytest.raises(ValueError, match="RefitConfig.hidden"):
        RefitConfig(datasets=(a,), init_from=a, hidden=(0, 8))


def test_label_fit_figures_against_hand_computed_values():
    # benchmarks/label_fit.py: a student whose arm commands are its teacher's deviations halved.
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks" / "label_fit.py"
    spec = importlib.util.spec_from_file_location("label_fit", path)
    label_fit = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(label_fit)
    label = np.zeros((4, 13))
    label[:, :7] = np.array([[1.0], [-1.0], [3.0], [-3.0]])  # mean 0, variance 5 per arm entry
    label[:, 7:] = 0.2
    pred = label.copy()
    pred[:, :7] *= 0.5
    pred[:, 7:] = 0.3
    fig = label_fit.fit_figures(pred, label)
    # arm: squared errors 0.25, 0.25, 2.25, 2.25 per entry -> MSE 1.25; SSE / SST = 5 / 20; slope 0.5
    np.testing.assert_allclose([fig["arm_mse"], fig["arm_r2"], fig["arm_gain"]], [1.25, 0.75, 0.5])
    # hand: a constant label (no variance) and an offset of 0.1 -> MSE 0.01, gain 0
    np.testing.assert_allclose([fig["hand_mse"], fig["hand_gain"]], [0.01, 0.0], atol=1e-12)
