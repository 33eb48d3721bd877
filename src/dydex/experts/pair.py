"""The privileged expert pair: the scripted thrower and the scripted catcher acting together."""

from __future__ import annotations

import numpy as np

from dydex.demos.scripted import ScriptedThrower, ScriptedThrowerConfig
from dydex.envs.handover import HandoverEnv
from dydex.envs.privileged import PrivilegedState
from dydex.experts.catcher import ScriptedCatcher, ScriptedCatcherConfig


class ThrowerExpert:
    """The scripted human-like thrower (`dydex.demos.scripted`) behind the experts' interface.

    It plans each throw from the true state at the episode's start and rehearses it in a private
    copy of the env's simulation (its forward model), so it holds the env it throws in.
    """

    def __init__(self, env: HandoverEnv, cfg: ScriptedThrowerConfig | None = None, seed: int = 0) -> None:
        self.scripted = ScriptedThrower(env, cfg, seed=seed)

    def act(self, state: PrivilegedState) -> np.ndarray:
        """The thrower's normalised action for the coming control step. Shape: (num_envs, 13)."""
        del state  # the scripted thrower reads the same true state through its env
        return self.scripted.act()


class ExpertPair:
    """Both privileged experts, in the form `dydex.eval.evaluate.rollout` drives a pair.

    Args:
        env: the batched env.
        seed: seed of the thrower's human-like variability.
        thrower, catcher: the experts' configs.
    """

    name = "experts"

    def __init__(
        self,
        env: HandoverEnv,
        seed: int = 0,
        thrower: ScriptedThrowerConfig | None = None,
        catcher: ScriptedCatcherConfig | None = None,
    ) -> None:
        self.thrower = ThrowerExpert(env, thrower, seed=seed)
        self.catcher = ScriptedCatcher(env, catcher)

    def act(self, env: HandoverEnv, obs: dict | None = None) -> tuple[dict[str, np.ndarray], None]:
        """Actions per agent for the coming step (and no thrower distribution: no KL figure)."""
        state = PrivilegedState.from_env(env)
        return {"thrower": self.thrower.act(state), "catcher": self.catcher.act(state)}, None
