"""The outcomes of a DAgger round's episodes: lost student episodes weighed, gaps by outcome."""

from __future__ import annotations

import numpy as np
import pytest

from dydex.rl.outcomes import EpisodeOutcomes


def _data(rows_before: int, num_envs: int = 3) -> dict[str, list]:
    return {"catcher_weight": [np.ones(num_envs, np.float32) for _ in range(rows_before)]}


def _step(data, outcomes, gap, weight=1.0):
    """One step: its samples appended with `weight`, the catcher's gap (num_envs, 2) recorded."""
    outcomes.record([np.asarray(gap, dtype=float)])
    data["catcher_weight"].append(np.full(3, weight, np.float32))


def test_a_lost_student_episode_has_its_rows_of_this_round_weighed_and_no_other():
    data = _data(rows_before=2)  # two rows of an earlier round
    o = EpisodeOutcomes(data, ["catcher"], num_envs=3, lost_weight=5.0)
    _step(data, o, [[1.0, 1.0], [0.0, 0.0], [2.0, 0.0]])
    _step(data, o, [[3.0, 1.0], [0.0, 2.0], [0.0, 0.0]], weight=2.0)  # weights from sample_weights
    # env 0 lost by the students, env 1 held, env 2 lost with the teacher acting: only env 0 weighed
    done, students, success = np.array([1, 1, 1], bool), np.array([1, 1, 0], bool), np.array([0, 1, 0], bool)
    o.finish(done, students, success)
    _step(data, o, [[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])
    o.finish(np.array([1, 0, 0], bool), np.array([1, 1, 1], bool), np.array([0, 0, 0], bool))
    w = np.stack(data["catcher_weight"])
    np.testing.assert_array_equal(w[:2], 1.0)  # the earlier round's rows stay
    np.testing.assert_array_equal(w[2], [5.0, 1.0, 1.0])
    np.testing.assert_array_equal(w[3], [10.0, 2.0, 2.0])  # multiplied into the other weights
    np.testing.assert_array_equal(w[4], [5.0, 1.0, 1.0])  # env 0's second episode, one row, lost too
    # gaps: mean over the action's entries per step; env 0 lost (1 + 5) then (1), env 1 held (0 + 2)
    assert o.stats() == {"student_lost": 2, "gap_lost": pytest.approx((1 + 5 + 1) / 3), "gap_held": 1.0}


def test_weight_one_leaves_the_weights_and_no_episodes_give_nan_gaps():
    data = _data(rows_before=0)
    o = EpisodeOutcomes(data, ["catcher"], num_envs=3, lost_weight=1.0)
    _step(data, o, np.ones((3, 2)))
    assert np.isnan(o.stats()["gap_lost"]) and np.isnan(o.stats()["gap_held"])
    o.finish(np.ones(3, bool), np.ones(3, bool), np.zeros(3, bool))
    np.testing.assert_array_equal(np.stack(data["catcher_weight"]), 1.0)
    stats = o.stats()
    assert (stats["student_lost"], stats["gap_lost"]) == (3, 1.0) and np.isnan(stats["gap_held"])
