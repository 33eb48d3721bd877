"""The thrower's past joint angles in its observation (`EnvConfig.thrower_history`).

With `thrower_history = h > 1` the thrower's observation ends in "q_prev" = q_{t-1} ... q_{t-h+1}:
the joint angles it observed on the previous steps, newest first, with the noise and bias they were
observed with (a sensor log, not a fresh draw). At a reset every frame is the episode's first
observation. The env builds the observation as for h = 1 and `JointHistory.fill` writes the part
in afterwards, once per step, so the frames follow the observations the policy was given.
"""

from __future__ import annotations

import numpy as np

from dydex.envs.layout import EnvLayout


class JointHistory:
    """The thrower's observed q of the last h - 1 steps, per env. Shape of `frames`: (n, h - 1, nq)."""

    def __init__(self, layout: EnvLayout, num_envs: int) -> None:
        self.obs = layout.obs["thrower"]
        self.state = layout.state
        nq = self.obs.size("q")
        self.frames = np.zeros((num_envs, layout.thrower_history - 1, nq))
        self.blank = np.zeros((num_envs, self.obs.size("q_prev")))
        """Stands in for q_prev while the env builds the observation (`fill` writes it)."""

    def reset(self, obs: dict[str, np.ndarray], env_ids: np.ndarray | None = None) -> None:
        """Start the history of `env_ids` (None: all) from their current observation, and write it in."""
        ids = slice(None) if env_ids is None else env_ids
        q = self.obs.read(obs["thrower"], "q")
        self.frames[ids] = q[ids, None, :]
        obs["thrower"][ids, self.obs["q_prev"]] = np.tile(q[ids], self.frames.shape[1])

    def fill(self, obs: dict[str, np.ndarray], info: dict) -> None:
        """After a step: write the history into `obs` (and into the finished envs' final observation
        and state), restart it for the envs that were reset, and push this step's q."""
        n = self.frames.shape[0]
        prev = self.frames.reshape(n, -1)
        if "final_obs" in info:
            done = np.flatnonzero(info["done"])
            info["final_obs"]["thrower"][done, self.obs["q_prev"]] = prev[done]
            info["final_state"][done, self.state["thrower.q_prev"]] = prev[done]
        obs["thrower"][:, self.obs["q_prev"]] = prev
        q = self.obs.read(obs["thrower"], "q")
        self.frames = np.concatenate([q[:, None, :], self.frames[:, :-1]], axis=1)
        if "final_obs" in info:
            self.reset(obs, np.flatnonzero(info["done"]))
