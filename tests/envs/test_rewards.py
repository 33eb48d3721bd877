"""Reward terms (Eq. 5-10) against hand-computed values."""

import math

import numpy as np
import pytest

from dydex.envs.rewards import (
    RewardConfig,
    action_penalty,
    catching_reward,
    contact_reward,
    distance_reward,
    hand_proximity_penalty,
    reward_terms,
)


def test_each_term_by_hand():
    assert distance_reward(np.array([0.1]))[0] == pytest.approx(math.exp(-1.0))
    assert catching_reward(np.array([0.0, 0.05])) == pytest.approx([1.0, math.exp(-0.5)])
    assert contact_reward(np.array([True, False])).tolist() == [1.0, 0.0]
    # Joint powers (2 * 3, -1 * 4) -> -sqrt(36 + 16)
    assert action_penalty(np.array([[2.0, -1.0]]), np.array([[3.0, 4.0]]))[0] == pytest.approx(
        -math.sqrt(52.0)
    )
    assert hand_proximity_penalty(np.array([0.2]))[0] == pytest.approx(-math.exp(-2.0))


def test_eq10_total_on_a_constructed_state():
    terms = reward_terms(
        RewardConfig(),
        l_target=np.array([0.05]),
        l_obj=np.array([0.1]),
        l_hand=np.array([0.3]),
        contact_left=np.array([True]),
        torque=np.array([[10.0, 0.0, 5.0]]),
        qvel=np.array([[2.0, 9.0, -4.0]]),
    )
    expected = (
        4 * math.exp(-0.5) + 0.5 * math.exp(-1.0) + 1.0 - 0.0001 * math.sqrt(400.0 + 400.0) - math.exp(-3.0)
    )
    assert sum(terms.values())[0] == pytest.approx(expected, rel=1e-12)
    assert terms["action"][0] == pytest.approx(-0.0001 * math.sqrt(800.0))


def test_weights_come_from_config():
    cfg = RewardConfig(dist=0.0, obj=2.0, contact=0.0, action=0.0, hand=0.0, distance_scale=5.0)
    terms = reward_terms(
        cfg,
        l_target=np.zeros(1),
        l_obj=np.array([0.2]),
        l_hand=np.zeros(1),
        contact_left=np.ones(1, bool),
        torque=np.ones((1, 2)),
        qvel=np.ones((1, 2)),
    )
    assert sum(terms.values())[0] == pytest.approx(2.0 * math.exp(-1.0))


def test_invalid_weight_names_the_field():
    with pytest.raises(ValueError, match="RewardConfig.hand"):
        RewardConfig(hand=-1.0)


def test_a_new_term_is_one_entry_and_one_weight(monkeypatch):
    # The recipe of docs/architecture.md: a term in TERMS, its weight a RewardConfig field.
    from dataclasses import dataclass

    from dydex.envs import EnvConfig, HandoverEnv, RandomizationConfig, rewards

    @dataclass(frozen=True)
    class WithHeight(RewardConfig):
        height: float = 2.0

    monkeypatch.setitem(rewards.TERMS, "height", lambda x, cfg: x.env.object_pos[:, 2])
    cfg = EnvConfig(
        num_envs=2,
        objects="cube",
        num_threads=1,
        reward=WithHeight(),
        randomization=RandomizationConfig(enabled=False),
    )
    env = HandoverEnv(cfg, seed=0)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.hold_action())
    np.testing.assert_allclose(info["reward_terms"]["height"], 2.0 * env.object_pos[:, 2])
    np.testing.assert_allclose(reward["thrower"], sum(info["reward_terms"].values()))
    env.close()
