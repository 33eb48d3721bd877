"""The agents' past joint angles in their observations (`EnvConfig.thrower_history`, `catcher_history`).

With `<agent>_history = h > 1` the agent's observation ends in "q_prev" = q_{t-1} ... q_{t-h+1}:
the joint angles it observed on the previous steps, newest first, with the noise and bias they were
observed with (a sensor log, not a fresh draw). At a reset every frame is the episode's first
observation. The env builds the observation as for h = 1 and `JointHistories.fill` writes the part
in afterwards, once per step, so the frames follow the observations the policy was given.
"""

from __future__ import annotations

import numpy as np

from dydex.envs.averages import ObservationAverages
from dydex.envs.layout import AGENTS, EnvLayout


class JointHistory:
    """One agent's observed q of the last h - 1 steps, per env. Shape of `frames`: (n, h - 1, nq)."""

    def __init__(self, layout: EnvLayout, agent: str, num_envs: int) -> None:
        self.agent = agent
        self.obs = layout.obs[agent]
        self.state_part = layout.state[f"{agent}.q_prev"]
        nq = self.obs.size("q")
        self.frames = np.zeros((num_envs, layout.joint_frames(agent) - 1, nq))
        self.blank = np.zeros((num_envs, self.obs.size("q_prev")))
        """Stands in for q_prev while the env builds the observation (`fill` writes it)."""

    def reset(self, obs: dict[str, np.ndarray], env_ids: np.ndarray | None = None) -> None:
        """Start the history of `env_ids` (None: all) from their current observation, and write it in."""
        ids = slice(None) if env_ids is None else env_ids
        q = self.obs.read(obs[self.agent], "q")
        self.frames[ids] = q[ids, None, :]
        obs[self.agent][ids, self.obs["q_prev"]] = np.tile(q[ids], self.frames.shape[1])

    def fill(self, obs: dict[str, np.ndarray], info: dict) -> None:
        """After a step: write the history into `obs` (and into the finished envs' final observation
        and state), restart it for the envs that were reset, and push this step's q."""
        n = self.frames.shape[0]
        prev = self.frames.reshape(n, -1)
        if "final_obs" in info:
            done = np.flatnonzero(info["done"])
            info["final_obs"][self.agent][done, self.obs["q_prev"]] = prev[done]
            info["final_state"][done, self.state_part] = prev[done]
        obs[self.agent][:, self.obs["q_prev"]] = prev
        q = self.obs.read(obs[self.agent], "q")
        self.frames = np.concatenate([q[:, None, :], self.frames[:, :-1]], axis=1)
        if "final_obs" in info:
            self.reset(obs, np.flatnonzero(info["done"]))


class JointHistories:
    """What the agents' observations keep of earlier steps: the `JointHistory` of every agent whose
    observation has frames of q, and the running averages (`envs.averages`). None: the paper's."""

    def __init__(
        self, layout: EnvLayout, num_envs: int, average_weight: float = 0.1, average_trend: float = 0.0
    ) -> None:
        self.agents = {a: JointHistory(layout, a, num_envs) for a in AGENTS if layout.joint_frames(a) > 1}
        self.averages = ObservationAverages(layout, average_weight, num_envs, average_trend)
        self.any = bool(self.agents or self.averages.entries)
        """Whether any observation keeps anything (else the env's state has no entry for it)."""

    def parts(self, agent: str) -> dict[str, np.ndarray]:
        """The placeholder parts ("q_prev", "<part>_avg", "<part>_vel") of `agent`'s observation ({} if
        none)."""
        frames = {"q_prev": self.agents[agent].blank} if agent in self.agents else {}
        return frames | self.averages.parts(agent)

    def reset(self, obs: dict[str, np.ndarray]) -> None:
        for h in self.agents.values():
            h.reset(obs)
        self.averages.reset(obs)

    def fill(self, obs: dict[str, np.ndarray], info: dict) -> None:
        for h in self.agents.values():
            h.fill(obs, info)
        self.averages.fill(obs, info)

    def state_dict(self) -> dict:
        return {a: h.frames.copy() for a, h in self.agents.items()} | {"averages": self.averages.state_dict()}

    def load_state_dict(self, state: dict | np.ndarray) -> None:
        """Restore a `state_dict` (a bare array: the thrower's, as envs with only its history wrote it)."""
        state = {"thrower": state} if isinstance(state, np.ndarray) else state
        for a, h in self.agents.items():
            h.frames[...] = state[a]
        if self.averages.entries:
            self.averages.load_state_dict(state["averages"])
