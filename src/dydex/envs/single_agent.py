"""The handover task with one agent on both arms (the paper's "w/o multi-agent" ablation), batched.

`SingleAgentHandoverEnv` keeps the multi-agent contract of `HandoverEnv` (per-agent dicts of
`(num_envs, dim)` arrays, `state()`, auto-reset, `info["final_obs"]`) with a single agent,
"agent", whose observation is the thrower's and the catcher's side by side and whose action drives
both arms (`layout.joint_obs` / `layout.joint_action`; by default 24 + 64 = 88 and 13 + 13 = 26).
So a learner and the tools built on the contract (the trainer, the evaluator) run the ablation
unchanged: the env, not an `if` in each of them, decides who the agents are.

`agent_obs` / `task_actions` translate between the task's agents and the learner's, for a caller
that steps the inner `HandoverEnv` itself (the evaluator measures episodes on it).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from dydex.envs.config import EnvConfig
from dydex.envs.handover import HandoverEnv
from dydex.envs.layout import AGENTS, DEFAULT_LAYOUT, EnvLayout

AGENT = "agent"


def joint_observation(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Both agents' observations side by side, thrower first. Shape: (..., 24 + 64)."""
    return np.concatenate([obs[a] for a in AGENTS], axis=-1)


def split_action(action: np.ndarray, layout: EnvLayout = DEFAULT_LAYOUT) -> dict[str, np.ndarray]:
    """A joint action (..., 26) as per-agent actions (..., 13): first the thrower's, then the catcher's."""
    action = np.asarray(action, dtype=np.float64)
    part = layout.joint_action
    if action.shape[-1:] != (part.dim,):
        raise ValueError(f"a joint action must end in {part.dim} entries, got shape {action.shape}")
    return {a: part.read(action, a) for a in AGENTS}


class SingleAgentHandoverEnv:
    """One agent, "agent", controls both arms of a batched `HandoverEnv` (ablation "w/o multi-agent").

    Args:
        cfg: the environment config (num_envs, objects, ...).
        seed: seed of the inner env's generator.
        env: an existing `HandoverEnv` to drive instead of building one from `cfg`.
    """

    possible_agents = (AGENT,)

    def __init__(self, cfg: EnvConfig | None = None, seed: int = 0, env: HandoverEnv | None = None) -> None:
        self.env = env if env is not None else HandoverEnv(cfg, seed)
        self.cfg = self.env.cfg
        self.num_envs = self.env.num_envs
        self.layout = self.env.layout
        self.agents = list(self.possible_agents)
        self.observation_space = spaces.Box(
            -np.inf, np.inf, shape=(self.layout.joint_obs.dim,), dtype=np.float64
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.layout.joint_action.dim,), dtype=np.float64)
        self.observation_spaces = {AGENT: self.observation_space}
        self.action_spaces = {AGENT: self.action_space}
        self.state_space = self.env.state_space

    # ------------------------------------------------------------------ task <-> learner

    def agent_obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The learner's observations from the task's (thrower, catcher). Shape: (num_envs, 88)."""
        return {AGENT: joint_observation(obs)}

    def task_actions(self, actions: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The task's actions (thrower, catcher) from the learner's, Shape: (num_envs, 26) each half."""
        if set(actions) != {AGENT}:
            raise KeyError(
                f"actions must hold exactly the agents {self.possible_agents}, got {sorted(actions)}"
            )
        action = np.asarray(actions[AGENT], dtype=np.float64)
        shape = (self.num_envs, *self.action_space.shape)
        if action.shape != shape:
            raise ValueError(f"actions['agent'] must have shape {shape}, got {action.shape}")
        return split_action(action, self.layout)

    @property
    def thrower_part(self) -> tuple[str, slice]:
        """The agent and the entries of its action that drive the thrower (what pi* regularises)."""
        return AGENT, self.layout.joint_action["thrower"]

    # ------------------------------------------------------------------ the contract

    @property
    def last_obs(self) -> dict[str, np.ndarray] | None:
        obs = self.env.last_obs
        return None if obs is None else self.agent_obs(obs)

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset every env. Returns {"agent": Shape (num_envs, 88)}."""
        return self.agent_obs(self.env.reset(seed))

    def step(self, actions: dict[str, np.ndarray]):
        """Advance one control step.

        Args:
            actions: {"agent": Shape (num_envs, 26)}, normalised to [-1, 1].
        Returns:
            obs, rewards, terminated, truncated ({"agent": (num_envs, ...)}), info: `HandoverEnv.step`'s,
            with "final_obs" (when present) as {"agent": (num_envs, 88)}.
        """
        obs, rewards, terminated, truncated, info = self.env.step(self.task_actions(actions))
        if "final_obs" in info:
            info["final_obs"] = self.agent_obs(info["final_obs"])
        # The task is shared: both arms get the same reward and end together.
        first = AGENTS[0]
        return (
            self.agent_obs(obs),
            {AGENT: rewards[first]},
            {AGENT: terminated[first]},
            {AGENT: truncated[first]},
            info,
        )

    def state(self) -> np.ndarray:
        """Critic state (Eq. 4). Shape: (num_envs, 120)."""
        return self.env.state()

    def state_dict(self) -> dict[str, Any]:
        return self.env.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env.load_state_dict(state)

    def close(self) -> None:
        self.env.close()
