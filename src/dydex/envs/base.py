"""A batched multi-agent env base in the style of Isaac Lab's `DirectMARLEnv`.

The base owns what every batched task shares: the seeded generator, decimation (physics steps per
control step), episode counters and time-outs, auto-reset of finished envs inside `step` with the
terminal observation and state kept in `info`, and the bookkeeping part of `state_dict`. A task
implements the hooks, each over all envs at once (arrays `(num_envs, ...)`, per-agent dicts):

    _pre_physics_step(actions)      validate the actions and write the controls
    _physics_step()                 advance the simulation `decimation` physics steps
    _get_dones_and_rewards()        -> reward, terminated, truncated, info   (after the physics)
    _get_observations()             -> per-agent observations of the current state
    _state(obs)                     -> the critic state for observations `obs`
    _reset_idx(env_ids)             reset a subset of envs
    _cache(on)                      optional: memoise reads while the state is fixed

`step` order (the generator is drawn in this order, so a seed fixes a rollout bit for bit):
actions -> physics -> dones and rewards -> observations -> `before_reset(ids)` if set -> resets
of the finished envs -> their fresh observations.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class BatchedMARLEnv:
    """Batched multi-agent env: shared episode bookkeeping, the task in the hooks (module doc).

    Args:
        num_envs: number of parallel envs.
        decimation: physics steps per control step.
        physics_dt: physics timestep, seconds.
        episode_length_s: episode length, seconds (the time-out).
        seed: seed of the generator every random draw of the env comes from.
    """

    possible_agents: tuple[str, ...] = ()

    def __init__(
        self, num_envs: int, decimation: int, physics_dt: float, episode_length_s: float, seed: int
    ) -> None:
        self.num_envs = int(num_envs)
        self.decimation = int(decimation)
        self.rng = np.random.default_rng(seed)
        self.physics_dt = physics_dt
        self.step_dt = physics_dt * decimation
        self.max_episode_length = int(round(episode_length_s / self.step_dt))
        if self.max_episode_length < 1:
            raise ValueError(
                f"EnvConfig.episode_length_s must be at least one control step ({self.step_dt:.4f} s), "
                f"got {episode_length_s}"
            )
        self.episode_length = np.zeros(self.num_envs, dtype=np.int64)
        """Control steps since each env's episode started. Shape: (num_envs,) int."""
        self._obs: dict[str, np.ndarray] | None = None
        self.before_reset: Callable[[np.ndarray], None] | None = None
        """Called by `step` with the ids of the envs that finished, before they are reset: their
        terminal physics state can still be read (e.g. the contacts that ended an episode). It must
        not change the state or draw from `rng`. None: nothing is called."""

    # ------------------------------------------------------------------ hooks

    def _pre_physics_step(self, actions: dict[str, np.ndarray]) -> None:
        raise NotImplementedError

    def _physics_step(self) -> None:
        raise NotImplementedError

    def _get_dones_and_rewards(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        raise NotImplementedError

    def _get_observations(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _state(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        raise NotImplementedError

    def _reset_idx(self, env_ids: np.ndarray) -> None:
        raise NotImplementedError

    def _cache(self, on: bool) -> None:
        """Between `_cache(True)` and `_cache(False)` the physics state does not change."""

    # ------------------------------------------------------------------ API

    def agent_obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The learner's observations from the task's: here the same agents (a view with other
        agents, e.g. `SingleAgentHandoverEnv`, maps them)."""
        return obs

    def task_actions(self, actions: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The task's actions from the learner's: here the same agents."""
        return actions

    @property
    def last_obs(self) -> dict[str, np.ndarray] | None:
        """The observations of the last `reset` or `step` (per agent, (num_envs, dim)); None before
        the first reset. Not a copy."""
        return self._obs

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset every env (reseeding the generator if `seed` is given). Returns the observations."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._reset_idx(np.arange(self.num_envs))
        self._obs = self._get_observations()
        return self._obs

    def state(self) -> np.ndarray:
        """The critic state for the current observations. Shape: (num_envs, state_dim)."""
        if self._obs is None:
            raise RuntimeError(f"{type(self).__name__}.state() needs the observations: call reset() first")
        return self._state(self._obs)

    def state_from(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The critic state for given observations and the current physics. Shape: (num_envs, state_dim)."""
        return self._state(obs)

    def step(self, actions: dict[str, np.ndarray]):
        """Advance one control step (`decimation` physics steps); reset the envs that finished.

        Args:
            actions: per agent, Shape: (num_envs, action_dim).
        Returns:
            obs, rewards, terminated, truncated, info: dicts per agent of (num_envs, ...) arrays
            (the task is shared: rewards, terminated and truncated are the same for every agent).
            info holds the task's entries and "done", "episode_length"; on any done "final_obs"
            (the observations before the reset) and "final_state".
        """
        self._pre_physics_step(actions)
        self._physics_step()
        self._cache(True)
        self.episode_length += 1
        reward, terminated, truncated, info = self._get_dones_and_rewards()
        obs = self._get_observations()
        done = terminated | truncated
        info["done"] = done
        info["episode_length"] = self.episode_length.copy()
        if done.any():
            info["final_obs"] = {a: o.copy() for a, o in obs.items()}
            info["final_state"] = self.state_from(obs)
            ids = np.flatnonzero(done)
            self._cache(False)
            if self.before_reset is not None:
                self.before_reset(ids)
            self._reset_idx(ids)
            fresh = self._get_observations()
            for a in self.possible_agents:
                obs[a][ids] = fresh[a][ids]
        self._obs = obs
        self._cache(False)
        agents = self.possible_agents
        return (
            obs,
            {a: reward.copy() for a in agents},
            {a: terminated.copy() for a in agents},
            {a: truncated.copy() for a in agents},
            info,
        )

    def state_dict(self) -> dict:
        """The bookkeeping to continue exactly where the env is (a task adds its own entries)."""
        return {
            "arrays": {"episode_length": self.episode_length.copy()},
            "obs": None if self._obs is None else {a: v.copy() for a, v in self._obs.items()},
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a `state_dict` taken from an env of the same config."""
        for k, v in state["arrays"].items():
            getattr(self, k)[...] = v
        self._obs = None if state["obs"] is None else {a: v.copy() for a, v in state["obs"].items()}
        self.rng.bit_generator.state = state["rng"]
