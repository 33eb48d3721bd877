"""Reward terms of the handover task (paper Eq. 5-10), each a named pure function.

All inputs are batched: `Shape: (num_envs,)` unless stated; distances in metres, torques in
N m, joint velocities in rad/s. The env logs each weighted term as `reward/<name>`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    """Weights of Eq. 10 and the distance scale of the exponential terms."""

    dist: float = 4.0
    """Weight of R_dist = exp(-k l_target) (Eq. 5)."""
    obj: float = 0.5
    """Weight of R_obj = exp(-k l_obj) (Eq. 6)."""
    contact: float = 1.0
    """Weight of R_contact = 1[catcher touches the object] (Eq. 7)."""
    action: float = 1e-4
    """Weight of P_action = -sqrt(sum_j (tau_j qdot_j)^2) (Eq. 8)."""
    hand: float = 1.0
    """Weight of P_hand = -exp(-k l_hand) (Eq. 9)."""
    distance_scale: float = 10.0
    """k in the exponential terms, 1/m."""

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"RewardConfig.{name} must be a finite number >= 0, got {value}")


def distance_reward(l_target: np.ndarray, k: float = 10.0) -> np.ndarray:
    """Eq. 5: R_dist = exp(-k l_target), l_target = |p_obj - p_target|."""
    return np.exp(-k * l_target)


def catching_reward(l_obj: np.ndarray, k: float = 10.0) -> np.ndarray:
    """Eq. 6: R_obj = exp(-k l_obj), l_obj = |p_obj - p_catcher_palm|."""
    return np.exp(-k * l_obj)


def contact_reward(contact_left: np.ndarray) -> np.ndarray:
    """Eq. 7: R_contact = 1[the catcher's hand touches the object]."""
    return np.asarray(contact_left, dtype=np.float64)


def action_penalty(torque: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Eq. 8: P_action = -sqrt(sum_j (tau_j qdot_j)^2), the norm of the joint powers.

    Args:
        torque: actuator torque per robot joint. Shape: (num_envs, n).
        qvel: joint velocity per robot joint. Shape: (num_envs, n).
    """
    power = torque * qvel
    return -np.sqrt(np.sum(power * power, axis=-1))


def hand_proximity_penalty(l_hand: np.ndarray, k: float = 10.0) -> np.ndarray:
    """Eq. 9: P_hand = -exp(-k l_hand), l_hand = |p_thrower_palm - p_catcher_palm|."""
    return -np.exp(-k * l_hand)


@dataclass(frozen=True)
class RewardInputs:
    """What the terms read, computed once per step by the env. Each Shape: (num_envs, ...)."""

    l_target: np.ndarray
    """|p_obj - p_target|, m."""
    l_obj: np.ndarray
    """|p_obj - p_catcher_palm|, m."""
    l_hand: np.ndarray
    """|p_thrower_palm - p_catcher_palm|, m."""
    contact_left: np.ndarray
    """The catcher's hand touches the object. bool."""
    torque: np.ndarray
    """Actuator torque per robot joint, N m. Shape: (num_envs, n)."""
    qvel: np.ndarray
    """Velocity per robot joint, rad/s. Shape: (num_envs, n)."""
    env: Any = None
    """The env itself, for a term that needs more than the above (read its public accessors)."""


RewardTerm = Callable[[RewardInputs, RewardConfig], np.ndarray]

# name -> unweighted term; the weight is the RewardConfig field of the same name. A new term is a
# function here, its entry in TERMS and its weight in RewardConfig: the env and the trainer's
# `reward/<name>` logs pick it up unchanged.
TERMS: dict[str, RewardTerm] = {
    "dist": lambda x, cfg: distance_reward(x.l_target, cfg.distance_scale),
    "obj": lambda x, cfg: catching_reward(x.l_obj, cfg.distance_scale),
    "contact": lambda x, cfg: contact_reward(x.contact_left),
    "action": lambda x, cfg: action_penalty(x.torque, x.qvel),
    "hand": lambda x, cfg: hand_proximity_penalty(x.l_hand, cfg.distance_scale),
}


def reward_terms(cfg: RewardConfig, **inputs: Any) -> dict[str, np.ndarray]:
    """The weighted terms of Eq. 10 (`TERMS`, each times its weight); their sum is the shared reward.

    R = 4 R_dist + 0.5 R_obj + R_contact + 0.0001 P_action + P_hand   (Eq. 10, default weights)
    `inputs`: the fields of `RewardInputs`.
    """
    x = RewardInputs(**inputs)
    return {name: getattr(cfg, name) * term(x, cfg) for name, term in TERMS.items()}
