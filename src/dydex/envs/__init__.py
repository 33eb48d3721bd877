"""The handover environment (batched, two agents) and its adapters to PettingZoo and Gymnasium.

Importing this package registers the Gymnasium ids "dydex/Handover-v0" and
"dydex/Handover-Unseen-v0" (see `adapters.register_envs`).
"""

from dydex.envs.adapters import (
    ENV_ID,
    TASKS,
    UNSEEN_ENV_ID,
    HandoverGymEnv,
    HandoverParallelEnv,
    make_env,
    register_envs,
)
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import HandoverEnv
from dydex.envs.rewards import RewardConfig
from dydex.envs.single_agent import SingleAgentHandoverEnv

# Idempotent: ids already in Gymnasium's registry (a re-import, a reload) are skipped.
register_envs()

__all__ = [
    "ENV_ID",
    "TASKS",
    "UNSEEN_ENV_ID",
    "EnvConfig",
    "HandoverEnv",
    "HandoverGymEnv",
    "HandoverParallelEnv",
    "RandomizationConfig",
    "RewardConfig",
    "SingleAgentHandoverEnv",
    "make_env",
    "register_envs",
]
