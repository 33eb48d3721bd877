"""The observations' bias and noise (paper Table "Randomization Parameters": N(0, 0.001) per
episode, N(0, 0.02) per step, additive), and how the noise meets the history of f.

`RandomizationConfig.feature_noise` says what a frame of f in the catcher's history tau_f carries:

- "step" (the table read literally): every step adds a fresh draw to the whole observation, so
  the frame f_{t-k} is re-noised on each of the steps it stays in the history;
- "frame": a frame's f gets its draw once, on the step it is observed, and keeps it while it
  ages in the history (the thrower's f and the catcher's f_t share it), as a real feature
  extractor's error on a frame does, and as `dydex.deploy.Runtime` keeps its history.

q, p_target and the frames of q ("q_prev", `envs.joint_history`) are noised per step in both.
"""

from __future__ import annotations

import numpy as np

from dydex.envs.config import RandomizationConfig
from dydex.envs.layout import AGENTS, EnvLayout


class ObservationNoise:
    """Adds the observation bias and noise; in "frame" mode keeps each frame's draw beside the history
    of f. Shape of `frames`: (num_envs, history, feature_dim), newest first."""

    def __init__(self, cfg: RandomizationConfig, layout: EnvLayout, history: np.ndarray) -> None:
        self.std = cfg.obs_noise_std if cfg.enabled else 0.0
        self.per_frame = cfg.feature_noise == "frame" and self.std > 0
        self.features = {a: layout.features(a) for a in AGENTS}
        self.frames = np.zeros_like(history)
        self.mask: dict[str, np.ndarray] | None = None
        """Per agent, 1 on the entries that get noise (`obs_noise_parts`; None: all)."""
        self.clean = {a: layout.obs[a]["arm_cmd"] for a in AGENTS if "arm_cmd" in layout.obs[a]}
        """Per agent, the part that is never noised nor biased: its own last arm command."""
        if cfg.obs_noise_parts:
            self.mask = {a: np.zeros(layout.obs[a].dim) for a in AGENTS}
            for name in cfg.obs_noise_parts:
                agent, _, part = name.partition(".")
                if agent not in AGENTS or part not in layout.obs[agent]:
                    raise ValueError(
                        f"RandomizationConfig.obs_noise_parts: no observation part {name!r}; the parts "
                        f"are {[f'{a}.{k}' for a in AGENTS for k in layout.obs[a].names]}"
                    )
                self.mask[agent][layout.obs[agent][part]] = 1.0

    def push(self, rng: np.random.Generator) -> None:
        """A new frame entered the history (`HandoverEnv.history` shifted by one): draw its noise."""
        if self.per_frame:
            new = rng.normal(0.0, self.std, self.frames[:, :1].shape)
            self.frames = np.concatenate([new, self.frames[:, :-1]], axis=1)

    def reset(self, rng: np.random.Generator, env_ids: np.ndarray) -> None:
        """The history of `env_ids` restarts as copies of one frame: one draw, copied as the frame is."""
        if self.per_frame:
            self.frames[env_ids] = rng.normal(0.0, self.std, (len(env_ids), 1, self.frames.shape[2]))

    def apply(
        self, obs: dict[str, np.ndarray], bias: dict[str, np.ndarray], rng: np.random.Generator
    ) -> dict[str, np.ndarray]:
        """`obs` plus the episode's `bias` and this step's noise, per agent."""
        n = self.frames.shape[0]
        frame_noise = {"thrower": self.frames[:, 0], "catcher": self.frames.reshape(n, -1)}
        for a in AGENTS:
            kept = obs[a][:, self.clean[a]].copy() if a in self.clean else None
            obs[a] = obs[a] + bias[a]
            if self.std > 0:
                draw = rng.normal(0.0, self.std, obs[a].shape)
                if self.per_frame:
                    draw[:, self.features[a]] = frame_noise[a]
                obs[a] = obs[a] + (draw if self.mask is None else draw * self.mask[a])
            if kept is not None:
                obs[a][:, self.clean[a]] = kept
        return obs
