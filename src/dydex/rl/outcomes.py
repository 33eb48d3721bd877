"""What each episode of a DAgger round came to, for the fit and for the log.

Imitation weighs every visited state alike, but a student that already holds most episodes loses
the others on a few states, where its commands part from the teacher's. `EpisodeOutcomes` follows
the episodes in which the learning students acted throughout (no teacher coin) and, when one
ends without success, multiplies the fit weights of its samples of this round by `lost_weight`
(`ExpertDistillConfig.lost_weight`; 1 leaves the fit as it was). Beside the fit it measures where
the students' commands part from the labels: the mean squared gap (mean over action entries, summed
over the learning agents) per step, over the lost and over the held student episodes of the round.
"""

from __future__ import annotations

import numpy as np

__all__ = ["EpisodeOutcomes"]


class EpisodeOutcomes:
    """Per env, the row of `data` (a DAgger's per-step lists, one array of `num_envs` samples per
    entry) at which its episode began and its running gap; `agents`: the learning ones. Made at a
    round's start: an episode that began before it counts from the round's first row."""

    def __init__(self, data: dict[str, list], agents: list[str], num_envs: int, lost_weight: float) -> None:
        self.data, self.agents, self.lost_weight = data, agents, lost_weight
        self.start = np.full(num_envs, self.rows(), dtype=np.int64)
        self.gap = np.zeros(num_envs)
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.totals = {"lost": [0.0, 0, 0], "held": [0.0, 0, 0]}  # gap sum, steps, episodes

    def rows(self) -> int:
        """Entries of the per-step data lists so far."""
        return len(self.data[f"{self.agents[0]}_weight"]) if self.agents else 0

    def record(self, gaps: list[np.ndarray]) -> None:
        """One step's student-minus-label commands of the learning agents, each (num_envs, act_dim)."""
        self.gap += sum(np.mean(g**2, axis=1) for g in gaps)
        self.steps += 1

    def finish(self, done: np.ndarray, students: np.ndarray, success: np.ndarray) -> None:
        """Close the episodes that ended after this step (`done`, (num_envs,)); those the students
        acted in throughout (`students`) and lost have the weights of their samples multiplied, in
        place, in the learning agents' `<agent>_weight` lists of `data`."""
        row, lost = self.rows(), done & students & ~success
        for outcome, mask in (("lost", lost), ("held", done & students & success)):
            t = self.totals[outcome]
            t[0], t[1], t[2] = t[0] + self.gap[mask].sum(), t[1] + self.steps[mask].sum(), t[2] + mask.sum()
        if self.lost_weight != 1.0:
            for i in np.flatnonzero(lost):
                for a in self.agents:
                    for k in range(self.start[i], row):
                        self.data[f"{a}_weight"][k][i] *= self.lost_weight
        self.start[done], self.gap[done], self.steps[done] = row, 0.0, 0

    def stats(self) -> dict[str, float]:
        """The round's student episodes lost, and the mean squared gap per step in lost and held ones."""
        lost, held = self.totals["lost"], self.totals["held"]
        return {
            "student_lost": int(lost[2]),
            "gap_lost": lost[0] / lost[1] if lost[1] else float("nan"),
            "gap_held": held[0] / held[1] if held[1] else float("nan"),
        }
