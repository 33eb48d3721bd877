"""Named layouts of the observations, the critic state and pi*'s input (paper Eq. 1-4, §III-B).

Every flat vector the env hands out is built here from named parts, and every consumer reads a
part by name, never by an offset typed in another file:

    env.layout.state["p_obj"]              # slice of HandoverEnv.state()
    env.layout.obs["catcher"]["tau_f"]     # slice of the catcher's observation
    env.layout.state["thrower.q"]          # a nested part: q_throw inside the state

The sizes come from the config (`EnvConfig.history`), the feature dimension and the robot's joint
counts (`RobotSpec`), so `--env.history 8` moves `p_obj` and every reader follows. With the
default config (history 6, the 13-joint sides of the default robot) the layouts are the paper's:

    thrower obs  {q (13), p_target (3), f (8)}                          = 24   (Eq. 2)
    catcher obs  {q (13), p_target (3), tau_f = f_t ... f_{t-5} (48)}   = 64   (Eq. 3)
    state        {thrower (24), catcher (64), qdot_thrower (13), qdot_catcher (13),
                  p_obj (3), v_obj (3)}                                 = 120  (Eq. 4)
    o*           {q_throw (13), p_target (3), p_obj (3)}                = 19   (pi*'s input)
    action       {arm (7), hand (6)} per agent                          = 13   (Eq. 1)
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dydex.envs.features import FEATURE_DIM

AGENTS = ("thrower", "catcher")


def check_agents(field: str, agents: Sequence[str]) -> None:
    """A ValueError naming `field` unless `agents` are among `AGENTS`, each once."""
    if set(agents) - set(AGENTS) or len(set(agents)) < len(agents):
        raise ValueError(f"{field} must be agents among {AGENTS}, each once, got {tuple(agents)}")


FEATURE_PART = {"thrower": "f", "catcher": "tau_f"}
"""Per agent, the name of the part of its observation that holds the visual features."""


class Layout:
    """Named, contiguous parts of one flat vector, in order.

    A part is a size or another `Layout`; a nested layout's parts are also reachable as
    "outer.inner". Shape of the vector it describes: (..., dim).
    """

    def __init__(self, parts: Sequence[tuple[str, int | Layout]]) -> None:
        self._slices: dict[str, slice] = {}
        self._top: list[str] = []
        offset = 0
        for name, part in parts:
            if name in self._slices or "." in name:
                raise ValueError(f"Layout part names must be unique and dot-free, got {name!r}")
            size = part.dim if isinstance(part, Layout) else int(part)
            if size < 0:
                raise ValueError(f"Layout part {name!r} has negative size {size}")
            self._slices[name] = slice(offset, offset + size)
            self._top.append(name)
            if isinstance(part, Layout):
                for sub, s in part._slices.items():
                    self._slices[f"{name}.{sub}"] = slice(offset + s.start, offset + s.stop)
            offset += size
        self.dim = offset

    @property
    def names(self) -> tuple[str, ...]:
        """The top-level parts, in order."""
        return tuple(self._top)

    def __getitem__(self, name: str) -> slice:
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(f"no part {name!r} in this layout; parts: {sorted(self._slices)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._slices

    def size(self, name: str) -> int:
        s = self[name]
        return s.stop - s.start

    def read(self, x: Any, name: str) -> Any:
        """Part `name` of `x` (numpy or torch), a view. Shape: (..., size(name))."""
        return x[..., self[name]]

    def join(self, parts: Mapping[str, Any]) -> Any:
        """The vector from its top-level parts (numpy or torch arrays of Shape (..., size)), in order."""
        missing = [n for n in self._top if n not in parts]
        if missing:
            raise KeyError(f"Layout.join needs every part, missing {missing}")
        return _cat([parts[n] for n in self._top])

    def spans(self) -> dict[str, tuple[int, int]]:
        """Every part (nested ones as "outer.inner") as (start, stop): a JSON-able description."""
        return {k: (s.start, s.stop) for k, s in self._slices.items()}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Layout) and self._slices == other._slices

    def __hash__(self) -> int:
        return hash(tuple(self.spans().items()))

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}={self.size(n)}" for n in self._top)
        return f"Layout({inner}; dim={self.dim})"


def _cat(parts: Iterable[Any]) -> Any:
    parts = list(parts)
    if parts and type(parts[0]).__module__.startswith("torch"):
        import torch

        return torch.cat(parts, dim=-1)
    return np.concatenate(parts, axis=-1)


@dataclass(frozen=True)
class EnvLayout:
    """All layouts of one env. Built by `make_layout` from the config and the robot."""

    obs: dict[str, Layout]
    """Per agent, its observation (Eq. 2-3)."""
    state: Layout
    """The critic state (Eq. 4): both observations (nested as "thrower.*", "catcher.*"), both
    agents' joint velocities, the object's position and linear velocity."""
    action: dict[str, Layout]
    """Per agent, its action (Eq. 1): arm joint-velocity targets, then hand joint-position targets."""
    human: Layout
    """o*, the human policy's input: q_throw, p_target, p_obj."""
    joint_obs: Layout
    """The single-agent ablation's observation: both observations side by side, thrower first."""
    joint_action: Layout
    """The single-agent ablation's action: both actions side by side, thrower first."""
    history: int
    """Frames of f in the catcher's observation."""
    thrower_history: int = 1
    """Frames of q_throw in the thrower's observation (1: the paper's, q_t only)."""
    catcher_history: int = 1
    """Frames of q_catch in the catcher's observation (1: the paper's, q_t only)."""
    averaged: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per agent, the parts whose running average ends its observation as "<part>_avg" (`envs.averages`)."""

    def joint_frames(self, agent: str) -> int:
        """Frames of q in `agent`'s observation (1: q_t only; h > 1: its part "q_prev" holds h - 1)."""
        return {"thrower": self.thrower_history, "catcher": self.catcher_history}[agent]

    def features(self, agent: str) -> slice:
        """The part of `agent`'s observation that holds f (the thrower) or its history (the catcher)."""
        return self.obs[agent][FEATURE_PART[agent]]

    def human_obs(self, state: Any) -> Any:
        """o* = (q_throw, p_target, p_obj) from critic states (numpy or torch). Shape: (..., 19).

        q_throw and p_target are the thrower's observed (noisy) ones, as the state holds them.
        """
        s = self.state
        return _cat([s.read(state, "thrower.q"), s.read(state, "thrower.p_target"), s.read(state, "p_obj")])

    def spans(self) -> dict:
        """A JSON-able description (recorded in checkpoints, compared on load)."""
        return {
            "obs": {a: v.spans() for a, v in self.obs.items()},
            "state": self.state.spans(),
            "action": {a: v.spans() for a, v in self.action.items()},
        }


def make_layout(
    joints: Mapping[str, int] | int = 13,
    history: int = 6,
    feature_dim: int = FEATURE_DIM,
    arm: Mapping[str, int] | int = 7,
    thrower_history: int = 1,
    catcher_history: int = 1,
    averaged: Sequence[str] = (),
    command: Sequence[str] = (),
    trend: bool = False,
) -> EnvLayout:
    """The layouts for observed joint counts per agent (`RobotSpec`'s 7 arm + 6 actuated hand joints),
    the catcher's feature `history`, the feature dimension and the frames of q_throw in the thrower's
    observation (`thrower_history` > 1 appends "q_prev" = q_{t-1} ... q_{t-h+1}, newest first) and of
    q_catch in the catcher's (`catcher_history`, the same), then the running averages of the
    `averaged` parts ("agent.part": "<part>_avg", same size; with `trend` also "<part>_vel" after
    them, `envs.averages`' tracker), then for the agents in `command`
    their last filtered arm command ("arm_cmd", one per arm joint). Ints apply to both agents."""
    q = joints if isinstance(joints, Mapping) else dict.fromkeys(AGENTS, int(joints))
    n_arm = arm if isinstance(arm, Mapping) else dict.fromkeys(AGENTS, int(arm))
    if history < 1:
        raise ValueError(f"make_layout: history must be >= 1, got {history}")
    frames = {"thrower": thrower_history, "catcher": catcher_history}
    for a, h in frames.items():
        if h < 1:
            raise ValueError(f"make_layout: {a}_history must be >= 1, got {h}")
    parts = {
        "thrower": [("q", q["thrower"]), ("p_target", 3), ("f", feature_dim)],
        "catcher": [("q", q["catcher"]), ("p_target", 3), ("tau_f", feature_dim * history)],
    }
    for a, h in frames.items():
        if h > 1:
            parts[a].append(("q_prev", q[a] * (h - 1)))
    avg: dict[str, tuple[str, ...]] = {}
    for name in averaged:
        agent, _, part = name.partition(".")
        sizes = dict(parts.get(agent, ()))
        if part not in sizes or part == "q_prev" or part in avg.get(agent, ()):
            raise ValueError(
                f"make_layout: averaged part {name!r} must be one of "
                f"{[f'{a}.{k}' for a in AGENTS for k, _ in parts[a] if k != 'q_prev']}, each once"
            )
        avg[agent] = avg.get(agent, ()) + (part,)
    for a, names in avg.items():
        sizes = dict(parts[a])
        parts[a] += [(f"{p}_avg", sizes[p]) for p in names]
        if trend:
            parts[a] += [(f"{p}_vel", sizes[p]) for p in names]
    check_agents("make_layout command", command)
    for a in command:
        parts[a].append(("arm_cmd", n_arm[a]))
    obs = {a: Layout(p) for a, p in parts.items()}
    state = Layout(
        [
            ("thrower", obs["thrower"]),
            ("catcher", obs["catcher"]),
            ("qdot_thrower", q["thrower"]),
            ("qdot_catcher", q["catcher"]),
            ("p_obj", 3),
            ("v_obj", 3),
        ]
    )
    action = {a: Layout([("arm", n_arm[a]), ("hand", q[a] - n_arm[a])]) for a in AGENTS}
    return EnvLayout(
        obs=obs,
        state=state,
        action=action,
        human=Layout([("q_throw", q["thrower"]), ("p_target", 3), ("p_obj", 3)]),
        joint_obs=Layout([(a, obs[a]) for a in AGENTS]),
        joint_action=Layout([(a, action[a]) for a in AGENTS]),
        history=int(history),
        thrower_history=int(thrower_history),
        catcher_history=int(catcher_history),
        averaged=avg,
    )


def layout_for(cfg: Any, robot: Any = None) -> EnvLayout:
    """The layouts of an env built from `cfg` (an EnvConfig) with `robot` (a RobotSpec; None: the
    joint counts of the default robot, 7 arm + 6 actuated hand joints per side)."""
    frames = {
        "thrower_history": cfg.thrower_history,
        "catcher_history": cfg.catcher_history,
        "averaged": tuple(getattr(cfg, "averaged", ())),
        "command": tuple(getattr(cfg, "command_obs", ())),
        "trend": getattr(cfg, "average_trend", 0.0) > 0,
    }
    if robot is None:
        return make_layout(history=cfg.history, **frames)
    sides = {a: robot.agent(a) for a in AGENTS}
    return make_layout(
        joints={a: len(s.joints) for a, s in sides.items()},
        history=cfg.history,
        arm={a: len(s.arm_joints) for a, s in sides.items()},
        **frames,
    )


DEFAULT_LAYOUT = make_layout()
"""The layouts of the default config (history 6) and robot: the paper's sizes."""
