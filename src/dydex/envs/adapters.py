"""The handover task behind standard interfaces: PettingZoo (two agents), batched single-agent, Gymnasium.

* `HandoverParallelEnv`: one episode at a time, `pettingzoo.ParallelEnv` (thrower, catcher).
* `SingleAgentHandoverEnv` (`envs.single_agent`): batched like `HandoverEnv`, one agent "agent"
  drives both arms (the paper's "w/o multi-agent" ablation): observation = thrower's (24) ++
  catcher's (64) = 88, action = thrower's (13) ++ catcher's (13) = 26.
* `HandoverGymEnv`: the same single agent, one episode at a time, `gymnasium.Env`.

The one-episode adapters keep one `HandoverEnv(num_envs=1)` per selected object and draw the
object of each episode at reset: `HandoverEnv` assigns objects to env slots once (env i gets object
i mod K), so a single slot would only ever see the first object. With one object the adapter
reproduces `HandoverEnv(num_envs=1).reset(seed)` and its steps exactly.

`HandoverEnv` resets finished envs inside `step`; the adapters return the terminal observation
(`info["final_obs"]`) on an episode's last step, as both APIs expect.

Task ids (`register_envs`, `make_env`): "dydex/Handover-v0" (training objects) and
"dydex/Handover-Unseen-v0" (held-out objects).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from dydex.assets.objects import CATALOGUE, ObjectSpec, resolve_objects
from dydex.envs.config import EnvConfig
from dydex.envs.handover import AGENTS, FAILURES, HandoverEnv
from dydex.envs.single_agent import SingleAgentHandoverEnv, joint_observation, split_action

__all__ = [
    "ENV_ID",
    "TASKS",
    "UNSEEN_ENV_ID",
    "HandoverGymEnv",
    "HandoverParallelEnv",
    "SingleAgentHandoverEnv",
    "joint_observation",
    "make_env",
    "register_envs",
    "split_action",
]

ENV_ID = "dydex/Handover-v0"
UNSEEN_ENV_ID = "dydex/Handover-Unseen-v0"
TASKS: dict[str, dict[str, Any]] = {ENV_ID: {"objects": "train"}, UNSEEN_ENV_ID: {"objects": "unseen"}}
"""EnvConfig fields that define each task id; other fields keep their defaults unless overridden."""

RENDER_SIZE = (480, 640)  # (height, width) of `render()` frames, within the scene's offscreen buffer
RENDER_CAMERA = "external"


def _check_render_mode(mode: str | None, modes: list[str]) -> str | None:
    if mode not in (None, *modes):
        raise ValueError(f"render_mode must be None or one of {modes}, got {mode!r}")
    return mode


def make_config(cfg: EnvConfig | None = None, **overrides: Any) -> EnvConfig:
    """`cfg` (default EnvConfig()) with the given fields replaced."""
    return replace(cfg or EnvConfig(), **overrides)


def make_env(
    name: str, *, multi_agent: bool = True, seed: int = 0, cfg: EnvConfig | None = None, **overrides: Any
) -> HandoverEnv | SingleAgentHandoverEnv:
    """A batched env for a task id: `HandoverEnv` (multi_agent) or `SingleAgentHandoverEnv`.

    The id's fields (its objects) replace those of `cfg`; `overrides` (EnvConfig fields, e.g.
    num_envs=64) replace both, as keyword arguments of `gymnasium.make` do.
    """
    if name not in TASKS:
        raise KeyError(f"unknown env id {name!r}; known: {sorted(TASKS)}")
    config = make_config(cfg, **{**TASKS[name], **overrides})
    return HandoverEnv(config, seed) if multi_agent else SingleAgentHandoverEnv(config, seed)


# ---------------------------------------------------------------------------------------- one env


def _one_object(obj: ObjectSpec) -> str | list[ObjectSpec]:
    # A catalogue object is selected by name (as EnvConfig.objects documents); a user object, which
    # has no name to look up, is passed as its spec, which `resolve_objects` also accepts.
    return obj.name if CATALOGUE.get(obj.name) == obj else [obj]


class _PerObjectEnvs:
    """One `HandoverEnv(num_envs=1)` per object; an episode runs in the env of one drawn object.

    Seeding: `reseed(seed)` gives env k the generator default_rng(seed) when there is one object
    (so that the adapter equals HandoverEnv(num_envs=1)), else the k-th child of SeedSequence(seed).
    """

    def __init__(self, cfg: EnvConfig, seed: int | None) -> None:
        self.objects = resolve_objects(cfg.objects)
        self.envs = [HandoverEnv(replace(cfg, num_envs=1, objects=_one_object(o))) for o in self.objects]
        # Per env, the first obs of the episode it auto-started on its last step, until it steps again.
        self._started: list[dict[str, np.ndarray] | None] = []
        self.reseed(seed)
        self.active = 0
        self.final_state: np.ndarray | None = None
        self._renderer = None

    @property
    def env(self) -> HandoverEnv:
        return self.envs[self.active]

    def reseed(self, seed: int | None) -> None:
        self._started = [None] * len(self.envs)  # started from the old generators: reset anew
        if len(self.envs) == 1:
            self.envs[0].rng = np.random.default_rng(seed)
            return
        for env, child in zip(self.envs, np.random.SeedSequence(seed).spawn(len(self.envs)), strict=True):
            env.rng = np.random.default_rng(child)

    def reset(self, rng: np.random.Generator, options: dict[str, Any] | None) -> dict[str, np.ndarray]:
        """Start an episode: `options["object"]` (a name) or a uniform draw. Each obs Shape: (dim,).

        An env whose last episode ended has already started the next one inside `step`; that start
        is used as is rather than reset twice, so one env stays step-for-step equal to HandoverEnv.
        """
        name = (options or {}).get("object")
        if name is not None:
            names = [o.name for o in self.objects]
            if name not in names:
                raise ValueError(f"options['object'] must be one of {names}, got {name!r}")
            self.active = names.index(name)
        elif len(self.envs) > 1:
            self.active = int(rng.integers(len(self.envs)))
        self.final_state = None
        started, self._started[self.active] = self._started[self.active], None
        obs = started if started is not None else self.env.reset()
        return {a: o[0].copy() for a, o in obs.items()}

    def step(self, actions: dict[str, np.ndarray]):
        """One control step of the active env.

        Returns obs (per agent, Shape: (dim,); the terminal one on the last step), reward (float),
        terminated, truncated (bool), info (python scalars; see `_info`).
        """
        batched = {a: np.asarray(actions[a], dtype=np.float64)[None] for a in AGENTS if a in actions}
        # Stepping on after an episode's end (without reset) continues the episode the env started.
        self._started[self.active] = self.final_state = None
        obs, rewards, terminated, truncated, info = self.env.step(batched)
        done = bool(info["done"][0])
        if done:
            # The inner env has already started the next episode; hand back where this one ended.
            self._started[self.active] = obs
            obs = info["final_obs"]
            self.final_state = info["final_state"][0]
        agent = AGENTS[0]
        return (
            {a: o[0].copy() for a, o in obs.items()},
            float(rewards[agent][0]),
            bool(terminated[agent][0]),
            bool(truncated[agent][0]),
            self._info(info),
        )

    def _info(self, info: dict) -> dict[str, Any]:
        return {
            "object": self.objects[self.active].name,
            "success": bool(info["success"][0]),
            "hit": bool(info["hit"][0]),
            "unstable": bool(info["unstable"]),
            "failures": tuple(k for k in FAILURES if info["failure_masks"][k][0]),
            "episode_length": int(info["episode_length"][0]),
            "reward_terms": {k: float(v[0]) for k, v in info["reward_terms"].items()},
        }

    def state(self) -> np.ndarray:
        """Critic state, the terminal one after an episode's last step. Shape: (120,)."""
        return (self.final_state if self.final_state is not None else self.env.state()[0]).copy()

    def frame(self) -> np.ndarray:
        """RGB frame of the external camera of the active env. Shape: (480, 640, 3), uint8.

        After an episode's last step the env has already reset, so this shows the next episode's start.
        """
        from dydex.sim.render import FrameRenderer  # a GL context only when a frame is asked for

        sim = self.env.groups[0].sim  # the active env's only object batch
        if self._renderer is None or self._renderer[0] != self.active:
            if self._renderer is not None:
                self._renderer[2].close()
            model = sim.get_model(0)
            self._renderer = (self.active, model, FrameRenderer(model, RENDER_SIZE[1], RENDER_SIZE[0]))
        _, model, renderer = self._renderer
        sim.get_model(0, out=model)  # this episode's randomised colours and parameters, in place
        return renderer.rgb(sim.get_data(0), RENDER_CAMERA)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer[2].close()
            self._renderer = None
        for env in self.envs:
            env.close()


class HandoverParallelEnv(ParallelEnv):
    """The two-agent task, one episode at a time, as a PettingZoo ParallelEnv.

    Args:
        cfg: the environment config (num_envs is ignored: one env).
        seed: seed of the generators until `reset(seed=...)` (None: fresh entropy).
        render_mode: None or "rgb_array" (frames of the external camera).
        **overrides: EnvConfig fields replacing those of `cfg`.

    `reset(options={"object": name})` chooses the episode's object; other option keys are ignored.
    Observations: thrower Shape: (24,), catcher Shape: (64,), float64; state Shape: (120,).
    """

    metadata = {"name": "dydex_handover_v0", "render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(
        self,
        cfg: EnvConfig | None = None,
        seed: int | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        self.render_mode = _check_render_mode(render_mode, self.metadata["render_modes"])
        self._pool = _PerObjectEnvs(make_config(cfg, **overrides), seed)
        inner = self._pool.envs[0]
        self.cfg = inner.cfg
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self.observation_spaces = dict(inner.observation_spaces)
        self.action_spaces = dict(inner.action_spaces)
        self.state_space = inner.state_space
        self._rng = np.random.default_rng(seed)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / inner.step_dt))}

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode. Returns (obs, infos), each a dict per agent."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._pool.reseed(seed)
        obs = self._pool.reset(self._rng, options)
        self.agents = list(self.possible_agents)
        info = {"object": self._pool.objects[self._pool.active].name}
        return obs, {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        """Both agents act. Returns obs, rewards, terminations, truncations, infos, each per agent.

        On the episode's last step the observations are the terminal ones and `agents` empties.
        """
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() before step()")
        obs, reward, terminated, truncated, info = self._pool.step(actions)
        agents = self.agents
        if terminated or truncated:
            self.agents = []
        return (
            obs,
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, terminated),
            dict.fromkeys(agents, truncated),
            {a: {**info, "reward_terms": dict(info["reward_terms"])} for a in agents},
        )

    def state(self) -> np.ndarray:
        """Critic state (Eq. 4), the terminal one after the last step. Shape: (120,)."""
        return self._pool.state()

    def render(self) -> np.ndarray | None:
        """An RGB frame (480, 640, 3) of the external camera with render_mode "rgb_array", else None."""
        return self._pool.frame() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self._pool.close()


class HandoverGymEnv(gymnasium.Env):
    """One agent drives both arms, one episode at a time, as a Gymnasium env ("dydex/Handover-v0").

    Args: as `HandoverParallelEnv`. Observation Shape: (88,), action Shape: (26,) in [-1, 1]
    (first 13 thrower, last 13 catcher). `reset(options={"object": name})` chooses the object.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(
        self,
        cfg: EnvConfig | None = None,
        seed: int | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        self.render_mode = _check_render_mode(render_mode, self.metadata["render_modes"])
        self._pool = _PerObjectEnvs(make_config(cfg, **overrides), seed)
        inner = self._pool.envs[0]
        self.cfg = inner.cfg
        self.layout = inner.layout
        self.observation_space = spaces.Box(
            -np.inf, np.inf, shape=(self.layout.joint_obs.dim,), dtype=np.float64
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.layout.joint_action.dim,), dtype=np.float64)
        self.state_space = inner.state_space
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / inner.step_dt))}
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode. Returns obs (88,) and info {"object": name}."""
        super().reset(seed=seed)
        if seed is not None:
            self._pool.reseed(seed)
        obs = self._pool.reset(self.np_random, options)
        return joint_observation(obs), {"object": self._pool.objects[self._pool.active].name}

    def step(self, action: np.ndarray):
        """Returns obs (88,) (the terminal one on the last step), reward, terminated, truncated, info."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        obs, reward, terminated, truncated, info = self._pool.step(split_action(action, self.layout))
        return joint_observation(obs), reward, terminated, truncated, info

    def state(self) -> np.ndarray:
        """Critic state (Eq. 4), the terminal one after the last step. Shape: (120,)."""
        return self._pool.state()

    def render(self) -> np.ndarray | None:
        """An RGB frame (480, 640, 3) of the external camera with render_mode "rgb_array", else None."""
        return self._pool.frame() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self._pool.close()


def register_envs() -> None:
    """Register the task ids with Gymnasium (`HandoverGymEnv`); ids already registered are left alone."""
    for env_id, kwargs in TASKS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="dydex.envs.adapters:HandoverGymEnv",
            # The id's fields replace those of a `cfg` passed to gymnasium.make, as in `make_env`.
            kwargs=dict(kwargs),
        )
