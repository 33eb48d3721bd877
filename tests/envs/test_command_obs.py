"""The last filtered arm command in an agent's observation (`EnvConfig.command_obs`), and an expert
acting through the filter (`experts.pair.through_filter`)."""

import numpy as np
import pytest

from dydex.envs import EnvConfig, HandoverEnv
from dydex.envs.config import RandomizationConfig
from dydex.envs.layout import DEFAULT_LAYOUT, make_layout
from dydex.experts.distill import ExpertDistillConfig
from dydex.experts.mix import MixConfig
from dydex.experts.pair import through_filter

W = (0.5, 0.35)


def _env(randomization: bool = False, **kw) -> HandoverEnv:
    rand = RandomizationConfig(enabled=randomization, action_noise_std=0.0, action_bias_std=0.0)
    cfg = EnvConfig(
        num_envs=3, objects="cube,sphere", num_threads=1, action_filter=W, randomization=rand, **kw
    )
    return HandoverEnv(cfg, seed=5)


def test_layout_ends_the_named_agents_observation_in_its_arm_command():
    lay = make_layout(command=("catcher",), averaged=("catcher.p_target",))
    assert lay.obs["catcher"].names == ("q", "p_target", "tau_f", "p_target_avg", "arm_cmd")
    assert lay.obs["catcher"]["arm_cmd"] == slice(67, 74)
    assert lay.obs["thrower"] == DEFAULT_LAYOUT.obs["thrower"]
    assert lay.state.dim == DEFAULT_LAYOUT.state.dim + 3 + 7
    with pytest.raises(
        ValueError, match=r"EnvConfig.command_obs must be agents among \('thrower', 'catcher'\)"
    ):
        EnvConfig(command_obs=("pilot",))
    with pytest.raises(ValueError, match="each once"):
        EnvConfig(command_obs=("catcher", "catcher"))
    with pytest.raises(ValueError, match=r"ExpertDistillConfig.invert_filter must be agents among"):
        ExpertDistillConfig(invert_filter=("pilot",))
    with pytest.raises(ValueError, match=r"MixConfig.invert_filter must be agents among"):
        MixConfig(invert_filter=("pilot",))


def test_the_part_is_the_filtered_command_without_noise_and_zero_after_a_reset():
    env = _env(randomization=True, command_obs=("thrower", "catcher"), episode_length_s=0.1)
    obs = env.reset(seed=1)
    rng = np.random.default_rng(0)
    prev = {a: np.zeros((3, 7)) for a in env.possible_agents}
    for a in env.possible_agents:
        np.testing.assert_array_equal(env.layout.obs[a].read(obs[a], "arm_cmd"), 0.0)
    resets = 0
    for _ in range(9):
        act = {a: rng.uniform(-0.5, 0.5, (3, 13)) for a in env.possible_agents}
        obs, *_, info = env.step(act)
        done = info["done"]
        resets += int(done.any())
        for i, a in enumerate(env.possible_agents):
            # cmd_t = w a_t + (1 - w) cmd_{t-1}, by hand; the observation noise (0.02) never reaches it.
            cmd = W[i] * act[a][:, :7] + (1 - W[i]) * prev[a]
            part = env.layout.obs[a]["arm_cmd"]
            np.testing.assert_allclose(obs[a][~done, part], cmd[~done], rtol=0, atol=1e-12)
            np.testing.assert_array_equal(obs[a][done, part], 0.0)
            if done.any():
                np.testing.assert_allclose(info["final_obs"][a][done, part], cmd[done], rtol=0, atol=1e-12)
                state = info["final_state"][:, env.layout.state[f"{a}.arm_cmd"]]
                np.testing.assert_allclose(state[done], cmd[done], rtol=0, atol=1e-12)
            noisy = env.layout.obs[a].read(obs[a], "p_target") - env.target
            assert np.abs(noisy).max() > 1e-3  # the rest of the observation is noised
            prev[a] = np.where(done[:, None], 0.0, cmd)
    assert resets == 1


def test_an_expert_through_the_filter_moves_as_without_it():
    env = _env()
    env.reset(seed=2)
    rng = np.random.default_rng(3)
    for _ in range(4):
        u = {a: rng.uniform(-0.2, 0.2, (3, 13)) for a in env.possible_agents}
        sent = {a: through_filter(env, a, u[a]) for a in env.possible_agents}
        for a in env.possible_agents:
            np.testing.assert_array_equal(sent[a][:, 7:], u[a][:, 7:])  # the hand is not filtered
        env.step(sent)
        for a in env.possible_agents:
            np.testing.assert_allclose(env.arm_command[a], u[a][:, :7], rtol=0, atol=1e-12)
    # A command the filter cannot reach in one step is clipped to the action range, not beyond it.
    big = {a: np.full((3, 13), 0.9) for a in env.possible_agents}
    sent = through_filter(env, "catcher", big["catcher"])
    assert sent[:, :7].max() == 1.0
    unfiltered = HandoverEnv(EnvConfig(num_envs=1, objects="cube", num_threads=1), seed=0)
    x = np.full((1, 13), 0.3)
    assert through_filter(unfiltered, "catcher", x) is x
