"""The PettingZoo, single-agent and Gymnasium adapters of the handover env."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

from dydex.envs import (
    ENV_ID,
    UNSEEN_ENV_ID,
    EnvConfig,
    HandoverEnv,
    HandoverGymEnv,
    HandoverParallelEnv,
    SingleAgentHandoverEnv,
    make_env,
    register_envs,
)
from dydex.envs.adapters import joint_observation, split_action

AGENTS = ("thrower", "catcher")


def _cfg(num_envs: int = 1, objects: str = "cube") -> EnvConfig:
    return EnvConfig(num_envs=num_envs, objects=objects, num_threads=1)


def _random_actions(rng: np.random.Generator, num_envs: int) -> dict[str, np.ndarray]:
    return {a: rng.uniform(-1.0, 1.0, (num_envs, 13)) for a in AGENTS}


# ------------------------------------------------------------------ PettingZoo


def test_parallel_api() -> None:
    env = HandoverParallelEnv(_cfg(), seed=0)
    parallel_api_test(env, num_cycles=300)
    env.close()


def test_parallel_api_two_objects() -> None:
    env = HandoverParallelEnv(_cfg(objects="cube,sphere"), seed=0)
    parallel_api_test(env, num_cycles=300)
    seen = {env.reset(seed=s)[1]["thrower"]["object"] for s in range(12)}
    assert seen == {"cube", "sphere"}
    obs, infos = env.reset(options={"object": "sphere"})
    assert infos["catcher"]["object"] == "sphere"
    env.close()


def test_parallel_seed() -> None:
    # pettingzoo 1.27: parallel_seed_test(parallel_env_fn, num_cycles) builds two envs with the function.
    parallel_seed_test(lambda: HandoverParallelEnv(_cfg(objects="cube,sphere")), num_cycles=100)


def test_parallel_spaces_and_types() -> None:
    env = HandoverParallelEnv(_cfg(), seed=0)
    assert env.metadata["name"] == "dydex_handover_v0"
    obs, infos = env.reset(seed=1)
    assert env.agents == list(AGENTS) and set(infos) == set(AGENTS)
    for a in AGENTS:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert obs[a].shape == env.observation_space(a).shape
    assert obs["thrower"].shape == (24,) and obs["catcher"].shape == (64,)
    assert env.state().shape == env.state_space.shape == (120,)
    obs, rewards, terms, truncs, infos = env.step({a: env.action_space(a).sample() for a in AGENTS})
    for a in AGENTS:
        assert type(rewards[a]) is float and type(terms[a]) is bool and type(truncs[a]) is bool
        assert env.observation_space(a).contains(obs[a])
    assert env.render() is None  # no render_mode
    env.close()


def test_parallel_matches_batched_env_and_returns_terminal_obs() -> None:
    """Lock-step with HandoverEnv(num_envs=1): the same steps, and the terminal obs on the last one."""
    env = HandoverParallelEnv(_cfg(), seed=0)
    ref = HandoverEnv(_cfg(), seed=0)
    obs, _ = env.reset(seed=7)
    ref_obs = ref.reset(seed=7)
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(200):
        actions = _random_actions(rng, 1)
        obs, rewards, terms, truncs, infos = env.step({a: actions[a][0] for a in AGENTS})
        ref_obs, ref_rew, ref_term, ref_trunc, ref_info = ref.step(actions)
        assert rewards["thrower"] == ref_rew["thrower"][0]
        assert terms["thrower"] == ref_term["thrower"][0] and truncs["thrower"] == ref_trunc["thrower"][0]
        if ref_info["done"][0]:
            episodes += 1
            assert env.agents == []
            for a in AGENTS:
                np.testing.assert_array_equal(obs[a], ref_info["final_obs"][a][0])
                # the inner env has already reset: its current obs is the next episode's first
                assert not np.array_equal(obs[a], ref_obs[a][0])
            np.testing.assert_array_equal(env.state(), ref_info["final_state"][0])
            obs, _ = env.reset()  # continues with the episode the batched env auto-started
        else:
            np.testing.assert_array_equal(env.state(), ref.state()[0])
        for a in AGENTS:
            np.testing.assert_array_equal(obs[a], ref_obs[a][0])
    assert episodes >= 3  # random actions end episodes within ~10 steps
    env.close()


def test_parallel_truncation_returns_terminal_obs() -> None:
    """Holding still (zero actions) runs into the time limit: truncation, with the terminal obs."""
    env = HandoverParallelEnv(_cfg(), seed=0)
    obs, _ = env.reset(seed=3)
    zero = {a: np.zeros(13) for a in AGENTS}
    steps = 0
    while env.agents:
        obs, _, terms, truncs, infos = env.step(zero)
        steps += 1
    assert truncs["thrower"] and not terms["thrower"] and steps == infos["thrower"]["episode_length"]
    assert steps == env._pool.env.max_episode_length
    with pytest.raises(RuntimeError):
        env.step(zero)
    first, _ = env.reset(seed=3)
    # the terminal obs is where the episode ended, not the next episode's start
    assert not np.array_equal(obs["thrower"], first["thrower"])
    env.close()


# ------------------------------------------------------------------ single agent, batched


def test_joint_observation_and_split_action() -> None:
    action = np.arange(2 * 26, dtype=float).reshape(2, 26)
    parts = split_action(action)
    np.testing.assert_array_equal(parts["thrower"], action[:, :13])
    np.testing.assert_array_equal(parts["catcher"], action[:, 13:])
    with pytest.raises(ValueError):
        split_action(np.zeros((2, 25)))
    obs = {"thrower": np.zeros((2, 24)), "catcher": np.ones((2, 64))}
    assert joint_observation(obs).shape == (2, 88)


def test_single_agent_shapes() -> None:
    env = SingleAgentHandoverEnv(_cfg(num_envs=3), seed=0)
    assert env.possible_agents == ("agent",)
    assert env.observation_spaces["agent"].shape == (88,) and env.action_spaces["agent"].shape == (26,)
    obs = env.reset(seed=0)
    assert set(obs) == {"agent"} and obs["agent"].shape == (3, 88)
    obs, reward, terminated, truncated, info = env.step({"agent": np.zeros((3, 26))})
    assert obs["agent"].shape == (3, 88)
    assert reward["agent"].shape == terminated["agent"].shape == truncated["agent"].shape == (3,)
    assert env.state().shape == (3, *env.state_space.shape)
    np.testing.assert_array_equal(env.last_obs["agent"], obs["agent"])
    with pytest.raises(ValueError, match=r"actions\['agent'\] must have shape \(3, 26\)"):
        env.step({"agent": np.zeros((3, 13))})
    with pytest.raises(KeyError, match="exactly the agents"):
        env.step({"thrower": np.zeros((3, 13)), "catcher": np.zeros((3, 13))})
    env.close()


def test_single_agent_step_equals_multi_agent_step() -> None:
    n = 4
    single = SingleAgentHandoverEnv(_cfg(num_envs=n), seed=0)
    multi = HandoverEnv(_cfg(num_envs=n), seed=0)
    obs = single.reset(seed=11)["agent"]
    ref = multi.reset(seed=11)
    np.testing.assert_array_equal(obs, np.concatenate([ref["thrower"], ref["catcher"]], axis=1))
    rng = np.random.default_rng(1)
    finals = 0
    for _ in range(60):
        action = rng.uniform(-1.0, 1.0, (n, 26))
        obs, reward, terminated, truncated, info = single.step({"agent": action})
        ref, r, te, tr, ref_info = multi.step({"thrower": action[:, :13], "catcher": action[:, 13:]})
        np.testing.assert_array_equal(obs["agent"], np.concatenate([ref["thrower"], ref["catcher"]], axis=1))
        np.testing.assert_array_equal(reward["agent"], r["thrower"])
        np.testing.assert_array_equal(terminated["agent"], te["thrower"])
        np.testing.assert_array_equal(truncated["agent"], tr["thrower"])
        np.testing.assert_array_equal(single.state(), multi.state())
        assert ("final_obs" in info) == ("final_obs" in ref_info)
        if "final_obs" in info:
            finals += 1
            joint = np.concatenate(
                [ref_info["final_obs"]["thrower"], ref_info["final_obs"]["catcher"]], axis=1
            )
            np.testing.assert_array_equal(info["final_obs"]["agent"], joint)
    assert finals > 0


# ------------------------------------------------------------------ Gymnasium


def test_gymnasium_make_and_check_env() -> None:
    env = gymnasium.make(ENV_ID, objects="cube")
    assert isinstance(env.unwrapped, HandoverGymEnv)
    obs, info = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (88,) and env.action_space.shape == (26,)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and isinstance(reward, float)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_gymnasium_ids_registered() -> None:
    register_envs()  # again: must not re-register or warn
    assert gymnasium.spec(ENV_ID).kwargs == {"objects": "train"}
    assert gymnasium.spec(UNSEEN_ENV_ID).kwargs == {"objects": "unseen"}


def test_gym_env_returns_terminal_obs() -> None:
    env = HandoverGymEnv(_cfg(), seed=0)
    ref = HandoverEnv(_cfg(), seed=0)
    env.reset(seed=5)
    ref.reset(seed=5)
    rng = np.random.default_rng(2)
    for _ in range(100):
        action = rng.uniform(-1.0, 1.0, 26)
        obs, reward, terminated, truncated, info = env.step(action)
        ref_obs, _, _, _, ref_info = ref.step(split_action(action[None]))
        if terminated or truncated:
            np.testing.assert_array_equal(obs, joint_observation(ref_info["final_obs"])[0])
            np.testing.assert_array_equal(env.state(), ref_info["final_state"][0])
            return
        np.testing.assert_array_equal(obs, joint_observation(ref_obs)[0])
    pytest.fail("no episode ended within 100 random steps")


def test_make_env() -> None:
    env = make_env(ENV_ID, num_envs=2, objects="cube", num_threads=1)
    assert isinstance(env, HandoverEnv) and env.num_envs == 2
    single = make_env(ENV_ID, multi_agent=False, num_envs=2, objects="cube", num_threads=1)
    assert isinstance(single, SingleAgentHandoverEnv) and single.reset(seed=0)["agent"].shape == (2, 88)
    with pytest.raises(KeyError):
        make_env("dydex/Nope-v0")


# ------------------------------------------------------------------ rendering


def test_render_rgb_array() -> None:
    env = HandoverParallelEnv(_cfg(), seed=0, render_mode="rgb_array")
    env.reset(seed=0)
    # Headless EGL is set up by the README's setup and tests/conftest.py: a failure here is a real one.
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.step({a: np.zeros(13) for a in AGENTS})
    assert env.render().shape == frame.shape  # the renderer is reused
    env.close()
