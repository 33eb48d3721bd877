"""Running averages of parts of an agent's observation (`EnvConfig.averaged`, `average_weight`,
`average_trend`).

For each listed part ("thrower.p_target", "thrower.f", ...) the agent's observation ends in
"<part>_avg" = m_t, with m_t = w o_t + (1 - w) m_{t-1} over the part's observed values o_t (the
same noisy readings the agent was given) and m_0 = o_0 at a reset. A memoryless actor cannot
average the per-step observation noise out over time; this low-pass copy beside the raw part
lets it, at the cost of lag, as a recurrent actor would learn to.

With a trend b = `average_trend` > 0 the average is an alpha-beta tracker, which follows a value
that moves at a steady rate without lag: with the prediction p = m_{t-1} + v_{t-1} and the residual
r = o_t - p, m_t = p + w r and v_t = v_{t-1} + b r, and the observation also ends in "<part>_vel" =
v_t (per control step). b = 0 keeps v = 0: the running average above. A frame of f (8 entries, the
last its visible flag) whose visible flag flips restarts its track (m = o, v = 0): an object that
comes into view or leaves it is a jump, not a motion. At a reset m_0 = o_0 and v_0 = 0.

The env builds the observation with placeholders and `ObservationAverages.fill` writes them, once
per step, as `envs.joint_history` does for the frames of q.
"""

from __future__ import annotations

import numpy as np

from dydex.envs.features import FEATURE_DIM
from dydex.envs.layout import AGENTS, FEATURE_PART, EnvLayout


def visible_flags(agent: str, part: str, size: int) -> np.ndarray | None:
    """The offsets of the visible flags in `agent`'s `part` if it holds frames of f (else None)."""
    if part != FEATURE_PART[agent]:
        return None
    return np.arange(FEATURE_DIM - 1, size, FEATURE_DIM)


def track(
    level: np.ndarray, trend: np.ndarray, o: np.ndarray, w: float, b: float, flags: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """One step of the average (b = 0) or tracker (b > 0) of the module doc for readings `o`, with
    `flags` the offsets of the visible flags (`visible_flags`). Shape of each array: (n, size)."""
    if b == 0:
        return w * o + (1.0 - w) * level, trend
    residual = o - (level + trend)
    new_level, new_trend = level + trend + w * residual, trend + b * residual
    if flags is not None:
        flip = (o[:, flags] > 0.5) != (level[:, flags] > 0.5)
        restart = np.repeat(flip, FEATURE_DIM, axis=1)
        new_level, new_trend = np.where(restart, o, new_level), np.where(restart, 0.0, new_trend)
    return new_level, new_trend


class ObservationAverages:
    """Per agent and averaged part, the running average (and trend) per env. Empty when nothing is
    averaged."""

    def __init__(self, layout: EnvLayout, weight: float, num_envs: int, trend: float = 0.0) -> None:
        self.weight, self.trend = weight, trend
        self.entries = []
        self.blank: dict[str, dict[str, np.ndarray]] = {a: {} for a in AGENTS}
        for a in AGENTS:
            obs = layout.obs[a]
            for p in layout.averaged.get(a, ()):
                vel = (obs[f"{p}_vel"], layout.state[f"{a}.{p}_vel"]) if trend > 0 else None
                flags = visible_flags(a, p, obs.size(p))
                self.entries.append((a, obs[p], obs[f"{p}_avg"], layout.state[f"{a}.{p}_avg"], vel, flags))
                for name in (f"{p}_avg", f"{p}_vel") if trend > 0 else (f"{p}_avg",):
                    self.blank[a][name] = np.zeros((num_envs, obs.size(p)))
        self.value = [np.zeros((num_envs, src.stop - src.start)) for _, src, *_ in self.entries]
        self.rate = [np.zeros_like(v) for v in self.value]

    def parts(self, agent: str) -> dict[str, np.ndarray]:
        """The placeholder "<part>_avg" (and "<part>_vel") parts of `agent`'s observation ({} if none)."""
        return self.blank[agent]

    def reset(self, obs: dict[str, np.ndarray], env_ids: np.ndarray | None = None) -> None:
        """Start the averages of `env_ids` (None: all) at their current observation, and write them in."""
        ids = slice(None) if env_ids is None else env_ids
        for (a, src, dst, _, vel, _), value, rate in zip(self.entries, self.value, self.rate, strict=True):
            value[ids] = obs[a][ids, src]
            rate[ids] = 0.0
            obs[a][ids, dst] = value[ids]
            if vel is not None:
                obs[a][ids, vel[0]] = 0.0

    def fill(self, obs: dict[str, np.ndarray], info: dict) -> None:
        """After a step: fold this step's observation into the averages and write them into `obs` (and
        into the finished envs' final observation and state); restart those that were reset."""
        w, b = self.weight, self.trend
        done = np.flatnonzero(info["done"]) if "final_obs" in info else None
        for i, (a, src, dst, state, vel, flags) in enumerate(self.entries):
            if done is not None:
                seen = info["final_obs"][a][done, src]
                final, final_rate = track(self.value[i][done], self.rate[i][done], seen, w, b, flags)
                info["final_obs"][a][done, dst] = final
                info["final_state"][done, state] = final
                if vel is not None:
                    info["final_obs"][a][done, vel[0]] = final_rate
                    info["final_state"][done, vel[1]] = final_rate
            self.value[i], self.rate[i] = track(self.value[i], self.rate[i], obs[a][:, src], w, b, flags)
            obs[a][:, dst] = self.value[i]
            if vel is not None:
                obs[a][:, vel[0]] = self.rate[i]
        if done is not None:
            self.reset(obs, done)

    def state_dict(self) -> list[np.ndarray]:
        return [v.copy() for v in self.value] + [r.copy() for r in self.rate]

    def load_state_dict(self, state: list[np.ndarray]) -> None:
        """Restore a `state_dict` (one without the trends: an env that wrote no trends)."""
        n = len(self.value)
        for v, s in zip(self.value, state[:n], strict=True):
            v[...] = s
        for r, s in zip(self.rate, state[n:], strict=False):
            r[...] = s
