"""The algorithm interface: what the trainer and the evaluator know of a learner, and the registry.

The trainer (`rl.trainer`) steps an env in the batched multi-agent contract and hands the learner
one control step at a time (rsl_rl's runner contract):

    actions = algo.act(obs, state)              # sample, and keep what `update` needs
    ... env.step(actions) ...
    algo.process_step(rewards, terminated, truncated, next_state)
    metrics = algo.update()                     # after `rollout_steps` steps: learn, clear the rollout
    algo.state_dict() / algo.load_state_dict()  # checkpoints (with the name, `algorithm`)
    algo.policy()                               # deterministic actors, for evaluation and export

A learner is chosen by `MAPPOConfig.algo` from `ALGORITHMS`: a name -> the class ("module:attr",
imported when used) and whether it learns on the single-agent view of the task
(`SingleAgentHandoverEnv`, the "w/o multi-agent" ablation) or on the task's own agents. A new
learner (SAC, CrossQ) is a new module implementing `Algorithm` and one `register_algorithm` call.
The name is recorded in every checkpoint (`"algorithm"`), so the evaluator rebuilds the same one.

Shapes: obs and actions are per-agent dicts of `(num_envs, dim)` tensors on the algorithm's
device; state `(num_envs, state_dim)`; rewards, terminated, truncated `(num_envs,)`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import torch


class Policy(Protocol):
    """A learner's deterministic actors."""

    agents: tuple[str, ...]

    def distributions(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.distributions.Normal]:
        """The action distribution of every agent (its mean is the deterministic action)."""
        ...


class Algorithm(Protocol):
    """A learner in the trainer's loop (module doc)."""

    name: str
    recorded: dict[str, Any]
    """Settings resolved at construction that the run's config.json records beside the config."""

    def act(self, obs: dict[str, torch.Tensor], state: torch.Tensor) -> dict[str, torch.Tensor]: ...

    def process_step(
        self,
        rewards: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        next_state: torch.Tensor,
    ) -> None: ...

    def update(self) -> dict[str, float]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def warm_start(self, agents: dict[str, Any], names: Iterable[str] = ()) -> None:
        """Networks and normalisers of `agents` (a checkpoint's "agents") for `names` (all if empty)."""
        ...

    def modules(self) -> list[torch.nn.Module]:
        """The modules replicas keep identical (broadcast from rank 0 at the start)."""
        ...

    def policy(self) -> Policy: ...


@dataclass(frozen=True)
class AlgorithmEntry:
    factory: Callable[..., Algorithm] | str
    """The class, or its import path "package.module:Class"; called as factory(env, cfg, device=...,
    generator=..., say=..., allreduce=...)."""
    single_agent: bool = False
    """Learn on `SingleAgentHandoverEnv` (one agent on both arms) instead of the task's agents."""


ALGORITHMS: dict[str, AlgorithmEntry] = {
    "mappo": AlgorithmEntry("dydex.rl.mappo:MAPPO"),
    "ppo": AlgorithmEntry("dydex.rl.mappo:MAPPO", single_agent=True),
}


def register_algorithm(
    name: str, factory: Callable[..., Algorithm] | str, single_agent: bool = False
) -> None:
    """Make `MAPPOConfig(algo=name)` train with `factory`."""
    ALGORITHMS[name] = AlgorithmEntry(factory, single_agent)


def algorithm_names() -> tuple[str, ...]:
    return tuple(ALGORITHMS)


def entry(name: str) -> AlgorithmEntry:
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; registered: {sorted(ALGORITHMS)}")
    return ALGORITHMS[name]


def learning_env(name: str, env: Any) -> Any:
    """The view of `env` (a `HandoverEnv`) that algorithm `name` learns on: `env` itself, or a
    `SingleAgentHandoverEnv` driving it."""
    if not entry(name).single_agent:
        return env
    from dydex.envs.single_agent import SingleAgentHandoverEnv

    return SingleAgentHandoverEnv(env=env)


def make_algorithm(name: str, env: Any, cfg: Any, **kwargs: Any) -> Algorithm:
    """Build algorithm `name` for `env` (its learning view, `learning_env`) with config `cfg`."""
    factory = entry(name).factory
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    algo = factory(env, cfg, **kwargs)
    algo.name = name
    return algo
