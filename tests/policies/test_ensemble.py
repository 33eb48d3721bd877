"""`dydex merge`: the merged network acts with its members' mean action and values, with each
member's own normalisers; the merged checkpoint loads and acts like any other; bad input is named."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dydex import cli
from dydex.checkpoints import expand_blocks, load, pack_blocks
from dydex.envs.handover import HandoverEnv
from dydex.eval.evaluate import PolicyPair, run_config, run_env_config
from dydex.policies.ensemble import (
    MergeConfig,
    SplitConfig,
    flatten_agent,
    merge,
    merge_agent,
    pad_agent,
    split,
)
from dydex.policies.human import OBS_DIM, HumanPolicy, HumanPolicyConfig, load_human_policy
from dydex.policies.pairing import PairConfig, pair
from dydex.rl.config import MAPPOConfig
from dydex.rl.mappo import Agent, AgentSpec
from dydex.serialize import from_jsonable

GEOMETRIC = Path(__file__).parents[2] / "checkpoints" / "mappo_cpu_geometric"
HUMAN = Path(__file__).parents[2] / "checkpoints" / "human"
SPEC = AgentSpec("catcher", obs_dim=7, act_dim=3, state_dim=9)


def _member(seed: int, hidden=(8, 6)) -> Agent:
    """A small agent with random weights and normalisers of its own (other means and variances)."""
    torch.manual_seed(seed)
    agent = Agent(SPEC, MAPPOConfig(hidden=hidden))
    for p in agent.parameters():
        p.data.normal_(0.0, 0.5)
    for norm in (agent.actor.obs_norm, agent.critic.state_norm, agent.critic.value_norm):
        norm.mean.normal_(0.0, 1.0)
        norm.var.uniform_(0.2, 3.0)
    return agent


def test_merged_agent_is_the_members_mean_action_and_value():
    members = [_member(s) for s in range(3)]
    merged = Agent(SPEC, MAPPOConfig(hidden=(24, 18)))
    merged.load_state_dict(merge_agent([m.state_dict() for m in members]))
    # Inputs around the members' statistics: no member's normalised input reaches its clip.
    obs, state = torch.randn(64, SPEC.obs_dim), torch.randn(64, SPEC.state_dim)
    with torch.no_grad():
        mean_action = torch.stack([m.actor(obs) for m in members]).mean(0)
        mean_value = torch.stack([m.critic.value(state) for m in members]).mean(0)
        assert torch.allclose(merged.actor(obs), mean_action, atol=1e-5)
        assert torch.allclose(merged.critic.value(state), mean_value, atol=1e-5)
    # The members' actions differ, so the check is not of one member against itself.
    assert (members[0].actor(obs) - members[1].actor(obs)).abs().max() > 0.1
    # sigma: the members' mean log sigma.
    expected = torch.stack([m.actor.log_std for m in members]).mean(0)
    assert torch.allclose(merged.actor.log_std, expected)


def test_a_merged_agent_flattens_into_members_of_its_mean():
    members = [_member(s) for s in range(3)]
    state = merge_agent([m.state_dict() for m in members])
    flat = flatten_agent(state, [8, 6], 3)
    assert [tuple(f["actor.net.2.weight"].shape) for f in flat] == [(6, 8)] * 3
    # Merged again, the flattened members are the merged agent, tensor for tensor.
    again = merge_agent(flat)
    assert all(torch.allclose(again[k], state[k], atol=1e-6) for k in state)
    # With a fourth agent, the merge of the flattened three and it is the mean of all four.
    fourth = _member(3)
    merged = Agent(SPEC, MAPPOConfig(hidden=(32, 24)))
    merged.load_state_dict(merge_agent([*flat, fourth.state_dict()]))
    obs, state_in = torch.randn(64, SPEC.obs_dim), torch.randn(64, SPEC.state_dim)
    with torch.no_grad():
        everyone = [*members, fourth]
        actions = torch.stack([m.actor(obs) for m in everyone]).mean(0)
        assert torch.allclose(merged.actor(obs), actions, atol=1e-5)
        values = torch.stack([m.critic.value(state_in) for m in everyone]).mean(0)
        assert torch.allclose(merged.critic.value(state_in), values, atol=1e-5)
    with pytest.raises(ValueError, match=r"merge: actor.net is \[24, 18\] wide, not 2 members of \[8, 6\]"):
        flatten_agent(state, [8, 6], 2)


def test_block_diagonal_weights_are_stored_as_their_blocks(tmp_path):
    blocks = torch.randn(3, 4, 5)
    dense = torch.block_diag(*blocks)
    other = torch.randn(12, 15)
    state = {"a.weight": dense, "a.bias": torch.zeros(12), "b.weight": other}
    packed = pack_blocks(state, ["a", "b"], 3)
    # a is block-diagonal: stored as its blocks; b is not: kept dense.
    assert set(packed) == {"a.weight_blocks", "a.bias", "b.weight"}
    assert torch.equal(packed["a.weight_blocks"], blocks)
    torch.save({"agents": {"catcher": packed}, "step": 3}, tmp_path / "c.pt")
    restored = load(tmp_path / "c.pt")["agents"]["catcher"]
    assert list(restored) == ["a.weight", "a.bias", "b.weight"]
    assert torch.equal(restored["a.weight"], dense) and torch.equal(restored["b.weight"], other)
    # A blob without blocks is returned as it is.
    assert expand_blocks(state) is state


def test_agent_widths_are_checked():
    with pytest.raises(ValueError, match=r"MAPPOConfig.agent_hidden\['thrower'\] must be a non-empty"):
        MAPPOConfig(agent_hidden={"thrower": (8, 0)})
    assert (
        Agent(SPEC, MAPPOConfig(hidden=(8, 6), agent_hidden={"catcher": (5,)})).actor.net[0].out_features == 5
    )


def test_members_of_other_networks_are_refused():
    with pytest.raises(ValueError, match="member 1 has another network"):
        merge_agent([_member(0).state_dict(), _member(1, hidden=(8, 6, 4)).state_dict()])
    with pytest.raises(ValueError, match="MergeConfig.checkpoints: give two or more, got 1"):
        MergeConfig(checkpoints=(GEOMETRIC,))
    with pytest.raises(ValueError, match="MergeConfig.flatten: merges of agent checkpoints only"):
        merge(MergeConfig(checkpoints=(HUMAN, HUMAN), flatten=True))


def test_merged_checkpoint_acts_as_its_members_mean_in_the_env(tmp_path):
    # Two members that act differently: the committed pair, and a copy with its catcher's last
    # layer perturbed.
    other = tmp_path / "other"
    shutil.copytree(GEOMETRIC, other)
    blob = torch.load(other / "checkpoint.pt", weights_only=False)
    torch.manual_seed(0)
    last = blob["agents"]["catcher"]["actor.net.6.weight"]
    last += 0.05 * torch.randn_like(last)
    torch.save(blob, other / "checkpoint.pt")
    cli.main(["merge", "--checkpoints", str(GEOMETRIC), str(other), "--out", str(tmp_path / "merged")])
    merged = tmp_path / "merged"
    # The thrower, which both members share exactly, is kept one member wide; the catcher is two.
    own = from_jsonable(
        MAPPOConfig, {k: v for k, v in run_config(GEOMETRIC)["algo"].items() if "hidden" in k}
    )
    config = run_config(merged)
    assert config["merge"]["kept"] == ["thrower"]
    assert config["algo"]["hidden"] == [2 * h for h in own.hidden]
    assert config["algo"]["agent_hidden"] == {"thrower": list(own.hidden_of("thrower"))}
    assert config["merge"]["member_hidden"]["catcher"] == list(own.hidden_of("catcher"))
    raw = torch.load(merged / "checkpoint.pt", weights_only=False)["agents"]
    assert all(torch.equal(v, blob["agents"]["thrower"][k]) for k, v in raw["thrower"].items())
    # The catcher's inner layers are stored as their two diagonal blocks.
    width = own.hidden_of("catcher")[0]
    assert raw["catcher"]["actor.net.2.weight_blocks"].shape == (2, width, width)
    # The committed pair is itself a merge: flattened, each input counts as its k members.
    flat = tmp_path / "flat"
    cli.main(["merge", "--flatten", "--checkpoints", str(GEOMETRIC), str(other), "--out", str(flat)])
    committed = run_config(GEOMETRIC)["merge"]
    config = run_config(flat)
    assert config["merge"]["members"] == committed["members"] * 2
    assert config["merge"]["member_hidden"] == committed["member_hidden"]
    assert config["algo"]["hidden"] == [2 * h for h in own.hidden]
    k = 2 * len(committed["members"])
    blocks = torch.load(flat / "checkpoint.pt", weights_only=False)["agents"]["catcher"][
        "actor.net.2.weight_blocks"
    ]
    assert blocks.shape == (k, width * 2 // k, width * 2 // k)

    env = HandoverEnv(run_env_config(GEOMETRIC, num_envs=2, objects="cube"), seed=0)
    obs = env.reset(seed=0)
    pairs = [PolicyPair(p, env) for p in (GEOMETRIC, other, merged, flat)]
    for _ in range(20):
        (a, b, m, f) = (p.act(env, obs)[0] for p in pairs)
        for agent in m:
            np.testing.assert_allclose(m[agent], (a[agent] + b[agent]) / 2, atol=1e-5)
            np.testing.assert_allclose(f[agent], m[agent], atol=1e-5)
        assert np.abs(a["catcher"] - b["catcher"]).max() > 1e-3
        obs, *_ = env.step(m)
    env.close()


def test_split_members_act_as_the_merge_merge_back_and_pair(tmp_path, capsys):
    # The committed pair is a merge of six catchers with one thrower kept.
    runs = split(SplitConfig(checkpoint=GEOMETRIC, out=tmp_path / "split"))
    committed = run_config(GEOMETRIC)
    widths = committed["merge"]["member_hidden"]
    n = len(committed["merge"]["members"])
    assert n == 6 and runs == [tmp_path / "split" / f"member{k}" for k in range(1, n + 1)]
    capsys.readouterr()
    cli.main(["split", "--checkpoint", str(GEOMETRIC), "--out", str(tmp_path / "split")])
    assert capsys.readouterr().out.splitlines()[1:] == list(map(str, runs))  # after its JSON line
    thrower = torch.load(GEOMETRIC / "checkpoint.pt", weights_only=False)["agents"]["thrower"]
    for run in runs:
        config = run_config(run)
        assert "merge" not in config and config["env"] == committed["env"]
        assert config["algo"]["hidden"] == widths["catcher"]
        assert config["algo"]["agent_hidden"] == {"thrower": widths["thrower"]}
        state = load(run / "checkpoint.pt")["agents"]
        assert all(torch.equal(v, thrower[k]) for k, v in state["thrower"].items())
        assert state["catcher"]["actor.net.2.weight"].shape == (widths["catcher"][1], widths["catcher"][0])
    cli.main(["merge", "--checkpoints", *map(str, runs), "--out", str(tmp_path / "again")])
    assert run_config(tmp_path / "again")["merge"]["kept"] == ["thrower"]
    # Members of other widths: member 3 beside the merge of members 1 and 2 (as one, twice as
    # wide) is padded to its width; their mean is (a_3 + (a_1 + a_2) / 2) / 2.
    cli.main(["merge", "--checkpoints", *map(str, runs[:2]), "--out", str(tmp_path / "ab_merged")])
    cli.main(
        ["merge", "--checkpoints", str(runs[2]), str(tmp_path / "ab_merged"), "--out", str(tmp_path / "wide")]
    )
    wide = run_config(tmp_path / "wide")
    assert wide["merge"]["member_hidden"]["catcher"] == [2 * h for h in widths["catcher"]]
    assert wide["algo"]["hidden"] == [4 * h for h in widths["catcher"]]
    env = HandoverEnv(run_env_config(GEOMETRIC, num_envs=2, objects="cube"), seed=0)
    obs = env.reset(seed=0)
    members = [PolicyPair(r, env) for r in runs]
    merged, again = PolicyPair(GEOMETRIC, env), PolicyPair(tmp_path / "again", env)
    padded = PolicyPair(tmp_path / "wide", env)
    for _ in range(10):
        m = merged.act(env, obs)[0]
        acts = [p.act(env, obs)[0]["catcher"] for p in members]
        np.testing.assert_allclose(np.mean(acts, axis=0), m["catcher"], atol=1e-5)
        np.testing.assert_allclose(again.act(env, obs)[0]["catcher"], m["catcher"], atol=1e-5)
        expected = (acts[2] + (acts[0] + acts[1]) / 2) / 2
        np.testing.assert_allclose(padded.act(env, obs)[0]["catcher"], expected, atol=1e-5)
        assert np.abs(acts[0] - acts[1]).max() > 1e-3  # the members differ
        obs, *_ = env.step(m)
    env.close()
    with pytest.raises(ValueError, match=f"SplitConfig.checkpoint: {runs[0]}/checkpoint.pt is no merge"):
        split(SplitConfig(checkpoint=runs[0], out=tmp_path / "none"))
    # A pair of the merge's thrower and member 2's catcher acts as each of them.
    cli.main(["pair", "--thrower", str(GEOMETRIC), "--catcher", str(runs[1]), "--out", str(tmp_path / "ab")])
    config = run_config(tmp_path / "ab")
    assert config["algo"]["hidden"] == widths["catcher"] and "merge" not in config
    env = HandoverEnv(run_env_config(GEOMETRIC, num_envs=2, objects="cube"), seed=1)
    obs = env.reset(seed=1)
    ab, second = PolicyPair(tmp_path / "ab", env), PolicyPair(runs[1], env)
    for _ in range(5):
        a, m = ab.act(env, obs)[0], merged.act(env, obs)[0]
        np.testing.assert_allclose(a["thrower"], m["thrower"], atol=1e-6)
        np.testing.assert_allclose(a["catcher"], second.act(env, obs)[0]["catcher"], atol=1e-6)
        obs, *_ = env.step(a)
    env.close()
    # A merge's catcher beside one thrower: the pair keeps the merge's record and stores its blocks,
    # so that `merge --flatten` weighs its n members as n and `split` splits it.
    cli.main(["pair", "--thrower", str(runs[0]), "--catcher", str(GEOMETRIC), "--out", str(tmp_path / "am")])
    record = run_config(tmp_path / "am")["merge"]
    assert record["kept"] == ["thrower"] and len(record["members"]) == n
    assert record["member_hidden"] == {"thrower": widths["thrower"], "catcher": widths["catcher"]}
    raw = torch.load(tmp_path / "am" / "checkpoint.pt", weights_only=False)["agents"]["catcher"]
    assert raw["actor.net.2.weight_blocks"].shape == (n, widths["catcher"][1], widths["catcher"][0])
    cli.main(
        [
            "merge",
            "--flatten",
            "--checkpoints",
            str(GEOMETRIC),
            str(tmp_path / "am"),
            "--out",
            str(tmp_path / "twice"),
        ]
    )
    assert len(run_config(tmp_path / "twice")["merge"]["members"]) == 2 * n
    assert len(split(SplitConfig(checkpoint=tmp_path / "am", out=tmp_path / "am_split"))) == n
    env = HandoverEnv(run_env_config(GEOMETRIC, num_envs=2, objects="cube"), seed=2)
    obs = env.reset(seed=2)
    twice = PolicyPair(tmp_path / "twice", env)
    for _ in range(5):
        m = merged.act(env, obs)[0]
        # The same n members twice: their mean is the committed merge's catcher.
        np.testing.assert_allclose(twice.act(env, obs)[0]["catcher"], m["catcher"], atol=1e-5)
        obs, *_ = env.step(m)
    env.close()
    other = run_config(runs[0])
    other["env"]["history"] = 4  # four frames of f in tau_f: not the thrower's env's
    (runs[0] / "config.json").write_text(json.dumps(other))
    with pytest.raises(ValueError, match=f"PairConfig.catcher: {runs[0]}/checkpoint.pt has observations"):
        pair(PairConfig(thrower=GEOMETRIC, catcher=runs[0], out=tmp_path / "bad"))


def test_members_with_other_observations_are_named(tmp_path):
    other = tmp_path / "other"
    shutil.copytree(GEOMETRIC, other)
    config = run_config(other)
    config["env"]["thrower_history"] = 1
    (other / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=f"MergeConfig.checkpoints: {other}/checkpoint.pt has observations"):
        merge(MergeConfig(checkpoints=(GEOMETRIC, other), out=tmp_path / "merged"))
    # Networks of another depth are named too.
    config["env"]["thrower_history"] = run_config(GEOMETRIC)["env"]["thrower_history"]
    config["algo"]["agent_hidden"] = {"thrower": [256, 128]}
    (other / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=f"MergeConfig.checkpoints: {other}/checkpoint.pt has hidden layers"):
        merge(MergeConfig(checkpoints=(GEOMETRIC, other), out=tmp_path / "merged"))


def test_a_padded_agent_acts_and_values_as_before():
    narrow, wide = _member(0), _member(1, hidden=(12, 9))
    padded = Agent(SPEC, MAPPOConfig(hidden=(12, 9)))
    padded.load_state_dict(pad_agent(narrow.state_dict(), [12, 9]))
    merged = Agent(SPEC, MAPPOConfig(hidden=(24, 18)))
    merged.load_state_dict(merge_agent([pad_agent(narrow.state_dict(), [12, 9]), wide.state_dict()]))
    obs, state = torch.randn(64, SPEC.obs_dim), torch.randn(64, SPEC.state_dim)
    with torch.no_grad():
        assert torch.allclose(padded.actor(obs), narrow.actor(obs), atol=1e-6)
        assert torch.allclose(padded.critic.value(state), narrow.critic.value(state), atol=1e-6)
        mean = (narrow.actor(obs) + wide.actor(obs)) / 2
        assert torch.allclose(merged.actor(obs), mean, atol=1e-5)
    assert padded.actor.net[0].weight[8:].abs().sum() == 0
    with pytest.raises(
        ValueError, match=r"merge: actor.net is \[12, 9\] wide, which does not fit in \[8, 6\]"
    ):
        pad_agent(wide.state_dict(), [8, 6])


def test_merged_pi_star_is_its_members_mean_action(tmp_path):
    # Members of pi* with their own weights, input statistics and sigma.
    members = []
    for seed in range(3):
        folder = tmp_path / f"pi{seed}"
        shutil.copytree(HUMAN, folder)
        policy = load_human_policy(folder)
        torch.manual_seed(seed)
        with torch.no_grad():
            for p in policy.net.parameters():
                p.add_(0.05 * torch.randn_like(p))
            policy.obs_mean.add_(0.1 * torch.randn(OBS_DIM))
            policy.obs_std.mul_(torch.empty(OBS_DIM).uniform_(0.7, 1.4))
            policy.std.mul_(1.0 + seed)
        torch.save(policy.state_dict(), folder / "policy.pt")
        members.append(policy)
    cli.main(
        [
            "merge",
            "--checkpoints",
            *(str(tmp_path / f"pi{s}") for s in range(3)),
            "--out",
            str(tmp_path / "pi"),
        ]
    )
    merged = load_human_policy(tmp_path / "pi")
    assert merged.cfg.hidden == tuple(3 * h for h in members[0].cfg.hidden)
    o_star = members[0].obs_mean + members[0].obs_std * torch.randn(64, OBS_DIM)
    with torch.no_grad():
        mean = torch.stack([m(o_star) for m in members]).mean(0)
        assert torch.allclose(merged(o_star), mean, atol=1e-5)
        assert (members[0](o_star) - members[1](o_star)).abs().max() > 0.05
    # sigma: the members' geometric mean, 6^(1/3) times the first member's.
    assert torch.allclose(merged.std, members[0].std * 6 ** (1 / 3), rtol=1e-5)
    with pytest.raises(ValueError, match="MergeConfig.checkpoints: .* is no pi"):
        merge(MergeConfig(checkpoints=(tmp_path / "pi0", GEOMETRIC), out=tmp_path / "bad"))
    other = HumanPolicy(HumanPolicyConfig(hidden=(8, 8)))
    (tmp_path / "pi9").mkdir()
    torch.save(other.state_dict(), tmp_path / "pi9" / "policy.pt")
    config = json.loads((HUMAN / "config.json").read_text())
    config["policy"]["hidden"] = [8, 8]
    (tmp_path / "pi9" / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="MergeConfig.checkpoints: .*pi9 has network"):
        merge(MergeConfig(checkpoints=(tmp_path / "pi0", tmp_path / "pi9"), out=tmp_path / "bad"))
