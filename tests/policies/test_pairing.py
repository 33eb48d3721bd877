"""`dydex pair` of agents whose runs saw other frames of q: each actor acts as in its own run, each
critic gives its own values on the pair's wider state, and what cannot be paired is named."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dydex import cli
from dydex.envs.handover import HandoverEnv
from dydex.envs.layout import AGENTS, layout_for
from dydex.eval.evaluate import PolicyPair, network_sizes, run_config, run_env_config
from dydex.policies.pairing import PairConfig, pair
from dydex.rl.config import MAPPOConfig
from dydex.rl.mappo import Agent, AgentSpec

GEOMETRIC = Path(__file__).parents[2] / "checkpoints" / "mappo_cpu_geometric"


def _agents(layout, hidden, seed: int) -> dict[str, Agent]:
    """Both agents for `layout` with random weights and normalisers of their own."""
    torch.manual_seed(seed)
    agents = {}
    for a in AGENTS:
        spec = AgentSpec(a, layout.obs[a].dim, layout.action[a].dim, layout.state.dim)
        agent = Agent(spec, MAPPOConfig(hidden=hidden))
        for p in agent.parameters():
            p.data.normal_(0.0, 0.3)
        for norm in (agent.actor.obs_norm, agent.critic.state_norm):
            norm.mean.normal_(0.0, 1.0)
            norm.var.uniform_(0.2, 3.0)
        agents[a] = agent
    return agents


def _run(out: Path, env, hidden=(8, 6), seed: int = 0) -> dict[str, Agent]:
    """A run directory of random agents trained (so its config.json says) in `env`."""
    config = run_config(GEOMETRIC)
    config = {k: v for k, v in config.items() if k != "merge"}
    config["env"] = json.loads(json.dumps(dataclasses.asdict(env)))
    config["algo"] = config["algo"] | {"hidden": list(hidden), "agent_hidden": {}}
    agents = _agents(layout_for(env), hidden, seed)
    out.mkdir(parents=True)
    blob = {"agents": {a: m.state_dict() for a, m in agents.items()}, "algorithm": "mappo"}
    torch.save(blob, out / "checkpoint.pt")
    (out / "config.json").write_text(json.dumps(config))
    return agents


def _near(norm, n: int) -> torch.Tensor:
    """Inputs around a normaliser's statistics (none reaches its clip)."""
    return (norm.mean + norm.var.sqrt() * torch.randn(n, norm.mean.shape[0], dtype=torch.float64)).float()


def test_a_four_frame_catcher_beside_a_one_frame_thrower(tmp_path):
    env = run_env_config(GEOMETRIC)
    assert env.catcher_history == 1
    thrower = _run(tmp_path / "thrower", env, seed=0)
    wide = dataclasses.replace(env, catcher_history=4)
    catcher = _run(tmp_path / "catcher", wide, seed=1)
    cli.main(
        ["pair", "--thrower", str(tmp_path / "thrower"), "--catcher", str(tmp_path / "catcher")]
        + ["--out", str(tmp_path / "pair")]
    )
    config = run_config(tmp_path / "pair")
    assert config["env"]["catcher_history"] == 4
    assert {k: v for k, v in config["env"].items() if k != "catcher_history"} == {
        k: v for k, v in run_config(tmp_path / "thrower")["env"].items() if k != "catcher_history"
    }
    layout, narrow = layout_for(run_env_config(tmp_path / "pair")), layout_for(env)
    assert layout == layout_for(wide) and layout.state.dim == narrow.state.dim + 3 * 13
    blob = torch.load(tmp_path / "pair" / "checkpoint.pt", weights_only=False)["agents"]
    algo = MAPPOConfig(**network_sizes(tmp_path / "pair"))
    paired = {}
    for a in AGENTS:
        spec = AgentSpec(a, layout.obs[a].dim, layout.action[a].dim, layout.state.dim)
        paired[a] = Agent(spec, algo)
        paired[a].load_state_dict(blob[a])
    torch.manual_seed(2)
    state = _near(paired["catcher"].critic.state_norm, 32)
    # The thrower's state without the catcher's past frames: the columns of every other part.
    keep = np.ones(layout.state.dim, dtype=bool)
    keep[layout.state["catcher.q_prev"]] = False
    with torch.no_grad():
        for a, source in (("thrower", thrower), ("catcher", catcher)):
            obs = _near(source[a].actor.obs_norm, 32)
            torch.testing.assert_close(paired[a].actor(obs), source[a].actor(obs))
        v = paired["thrower"].critic.value(state)
        torch.testing.assert_close(v, thrower["thrower"].critic.value(state[:, keep]))
        v = paired["catcher"].critic.value(state)
        torch.testing.assert_close(v, catcher["catcher"].critic.value(state))
    # The new columns: weight 0, the catcher's statistics of its frames.
    frames = layout.state["catcher.q_prev"]
    assert torch.count_nonzero(blob["thrower"]["critic.net.0.weight"][:, frames]) == 0
    torch.testing.assert_close(
        blob["thrower"]["critic.state_norm.var"][frames], catcher["catcher"].critic.state_norm.var[frames]
    )
    # The pair loads and acts in its own env as any run does.
    handover = HandoverEnv(run_env_config(tmp_path / "pair", num_envs=2, objects="cube"), seed=0)
    obs = handover.reset(seed=0)
    actions = PolicyPair(tmp_path / "pair", handover).act(handover, obs)[0]
    with torch.no_grad():
        expected = paired["catcher"].actor(torch.as_tensor(obs["catcher"], dtype=torch.float32))
    np.testing.assert_allclose(actions["catcher"], expected.numpy(), atol=1e-6)
    handover.close()


def test_a_catcher_that_reads_other_features_is_named(tmp_path):
    env = run_env_config(GEOMETRIC)
    _run(tmp_path / "thrower", env)
    _run(tmp_path / "catcher", dataclasses.replace(env, history=4), seed=1)
    with pytest.raises(ValueError, match=r"PairConfig.catcher: .*catcher/checkpoint.pt has observations"):
        pair(PairConfig(thrower=tmp_path / "thrower", catcher=tmp_path / "catcher", out=tmp_path / "bad"))
    assert not (tmp_path / "bad").exists()
    # A catcher whose run saw the thrower with other frames: its critic reads a thrower.q_prev the
    # pair's state does not have.
    _run(tmp_path / "other", dataclasses.replace(env, thrower_history=2), seed=2)
    with pytest.raises(
        ValueError, match=r"PairConfig.catcher: .*other/checkpoint.pt: .*'thrower.q_prev' \(13\)"
    ):
        pair(PairConfig(thrower=tmp_path / "thrower", catcher=tmp_path / "other", out=tmp_path / "bad"))
    assert not (tmp_path / "bad").exists()


def test_a_catcher_that_tracks_its_features_beside_a_thrower_that_does_not(tmp_path):
    env = run_env_config(GEOMETRIC)
    assert env.averaged == ()
    _run(tmp_path / "thrower", env, seed=0)
    tracked = dataclasses.replace(env, averaged=("catcher.tau_f",), average_weight=0.3, average_trend=0.05)
    catcher = _run(tmp_path / "catcher", tracked, seed=1)
    pair(PairConfig(thrower=tmp_path / "thrower", catcher=tmp_path / "catcher", out=tmp_path / "pair"))
    paired_env = run_env_config(tmp_path / "pair")
    assert (paired_env.averaged, paired_env.average_weight, paired_env.average_trend) == (
        ("catcher.tau_f",),
        0.3,
        0.05,
    )
    layout = layout_for(paired_env)
    assert layout.obs["catcher"].names == ("q", "p_target", "tau_f", "tau_f_avg", "tau_f_vel")
    assert layout.obs["thrower"] == layout_for(env).obs["thrower"]
    blob = torch.load(tmp_path / "pair" / "checkpoint.pt", weights_only=False)["agents"]
    spec = AgentSpec("catcher", layout.obs["catcher"].dim, layout.action["catcher"].dim, layout.state.dim)
    paired = Agent(spec, MAPPOConfig(**network_sizes(tmp_path / "pair")))
    paired.load_state_dict(blob["catcher"])
    torch.manual_seed(3)
    obs = _near(catcher["catcher"].actor.obs_norm, 16)
    with torch.no_grad():
        torch.testing.assert_close(paired.actor(obs), catcher["catcher"].actor(obs))
    # A thrower that averages its own parts with another weight cannot share the pair's one env.
    _run(
        tmp_path / "avg_thrower",
        dataclasses.replace(env, averaged=("thrower.f",), average_weight=0.5),
        seed=2,
    )
    with pytest.raises(ValueError, match=r"PairConfig: the thrower averages \['thrower.f'\] and the catcher"):
        pair(PairConfig(thrower=tmp_path / "avg_thrower", catcher=tmp_path / "catcher", out=tmp_path / "bad"))
    assert not (tmp_path / "bad").exists()
