"""The privileged expert pair: the scripted thrower and the scripted catcher acting together."""

from __future__ import annotations

import numpy as np

from dydex.demos.scripted import ScriptedThrower, ScriptedThrowerConfig
from dydex.envs.handover import AGENTS, HandoverEnv
from dydex.envs.layout import check_agents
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


def through_filter(env: HandoverEnv, agent: str, action: np.ndarray) -> np.ndarray:
    """`action` with its arm part a chosen so that the env's filtered arm command
    (`EnvConfig.action_filter`, cmd_t = w a + (1 - w) cmd_{t-1}) is the arm part given: a = (u - (1 -
    w) cmd_{t-1}) / w, clipped to [-1, 1]. An expert acting through it moves as without the filter
    (up to the clip). Shape: (num_envs, 13)."""
    w = env.cfg.action_filter[AGENTS.index(agent)]
    if w == 1.0:
        return action
    arm = env.layout.action[agent]["arm"]
    out = action.copy()
    out[:, arm] = np.clip((action[:, arm] - (1.0 - w) * env.arm_command[agent]) / w, -1.0, 1.0)
    return out


class ExpertPair:
    """Both privileged experts, in the form `dydex.eval.evaluate.rollout` drives a pair.

    Args:
        env: the batched env.
        seed: seed of the thrower's human-like variability.
        thrower, catcher: the experts' configs.
        invert_filter: the agents whose expert acts through the env's arm filter (`through_filter`);
            the others' commands pass the filter as they are.
    """

    name = "experts"

    def __init__(
        self,
        env: HandoverEnv,
        seed: int = 0,
        thrower: ScriptedThrowerConfig | None = None,
        catcher: ScriptedCatcherConfig | None = None,
        invert_filter: tuple[str, ...] = (),
    ) -> None:
        check_agents("ExpertPair.invert_filter", invert_filter)
        self.thrower = ThrowerExpert(env, thrower, seed=seed)
        self.catcher = ScriptedCatcher(env, catcher)
        self.env = env
        self.invert_filter = tuple(invert_filter)

    def command(self, agent: str, action: np.ndarray) -> np.ndarray:
        """An expert's action as it is sent to the env: through the filter if `invert_filter` holds it."""
        return through_filter(self.env, agent, action) if agent in self.invert_filter else action

    def act(self, env: HandoverEnv, obs: dict | None = None) -> tuple[dict[str, np.ndarray], None]:
        """Actions per agent for the coming step (and no thrower distribution: no KL figure)."""
        state = PrivilegedState.from_env(env)
        acts = {"thrower": self.thrower.act(state), "catcher": self.catcher.act(state)}
        return {a: self.command(a, v) for a, v in acts.items()}, None
