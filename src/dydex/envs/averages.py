"""Running averages of parts of an agent's observation (`EnvConfig.averaged`, `average_weight`).

For each listed part ("thrower.p_target", "thrower.f", ...) the agent's observation ends in
"<part>_avg" = m_t, with m_t = w o_t + (1 - w) m_{t-1} over the part's observed values o_t (the
same noisy readings the agent was given) and m_0 = o_0 at a reset. A memoryless actor cannot
average the per-step observation noise out over time; this low-pass copy beside the raw part
lets it, at the cost of lag, as a recurrent actor would learn to. The env builds the observation
with a placeholder and `ObservationAverages.fill` writes it, once per step, as
`envs.joint_history` does for the frames of q.
"""

from __future__ import annotations

import numpy as np

from dydex.envs.layout import AGENTS, EnvLayout


class ObservationAverages:
    """Per agent and averaged part, the running average per env. Empty when nothing is averaged."""

    def __init__(self, layout: EnvLayout, weight: float, num_envs: int) -> None:
        self.weight = weight
        self.entries = [
            (a, layout.obs[a][p], layout.obs[a][f"{p}_avg"], layout.state[f"{a}.{p}_avg"])
            for a in AGENTS
            for p in layout.averaged.get(a, ())
        ]
        self.value = [np.zeros((num_envs, src.stop - src.start)) for _, src, _, _ in self.entries]
        self.blank = {
            a: {f"{p}_avg": np.zeros((num_envs, layout.obs[a].size(p))) for p in layout.averaged.get(a, ())}
            for a in AGENTS
        }

    def parts(self, agent: str) -> dict[str, np.ndarray]:
        """The placeholder "<part>_avg" parts of `agent`'s observation ({} if none)."""
        return self.blank[agent]

    def reset(self, obs: dict[str, np.ndarray], env_ids: np.ndarray | None = None) -> None:
        """Start the averages of `env_ids` (None: all) at their current observation, and write them in."""
        ids = slice(None) if env_ids is None else env_ids
        for (a, src, dst, _), value in zip(self.entries, self.value, strict=True):
            value[ids] = obs[a][ids, src]
            obs[a][ids, dst] = value[ids]

    def fill(self, obs: dict[str, np.ndarray], info: dict) -> None:
        """After a step: fold this step's observation into the averages and write them into `obs` (and
        into the finished envs' final observation and state); restart those that were reset."""
        w = self.weight
        done = np.flatnonzero(info["done"]) if "final_obs" in info else None
        for i, (a, src, dst, state) in enumerate(self.entries):
            if done is not None:
                final = w * info["final_obs"][a][done, src] + (1 - w) * self.value[i][done]
                info["final_obs"][a][done, dst] = final
                info["final_state"][done, state] = final
            self.value[i] = w * obs[a][:, src] + (1 - w) * self.value[i]
            obs[a][:, dst] = self.value[i]
        if done is not None:
            self.reset(obs, done)

    def state_dict(self) -> list[np.ndarray]:
        return [v.copy() for v in self.value]

    def load_state_dict(self, state: list[np.ndarray]) -> None:
        for v, s in zip(self.value, state, strict=True):
            v[...] = s
