"""Episode metrics on constructed episodes: hit, success, failures, and the human-likeness figures."""

from __future__ import annotations

import numpy as np
import pytest

from dydex.envs.handover import FAILURES
from dydex.eval.metrics import (
    Outcome,
    episode_outcome,
    flight_apex,
    jerk_rms,
    path_curvature,
    release_step,
    summarise,
    throw_figures,
    throw_window,
)

T = 180  # control steps of a 3 s episode at 60 Hz


def _flags(length: int, on: range) -> np.ndarray:
    flags = np.zeros(length, dtype=bool)
    flags[list(on)] = True
    return flags


def test_hit_without_success_touch_then_time_out_empty_handed():
    catcher = _flags(T, range(20, 25))  # touched, then the object is gone
    o = episode_outcome("cube", catcher, np.zeros(T, bool), T)
    assert (o.hit, o.success, o.length, o.failures) == (True, False, T, ())


def test_success_caught_and_held_to_the_time_out():
    catcher = _flags(T, range(30, T))
    o = episode_outcome("cube", catcher, np.zeros(T, bool), T)
    assert (o.hit, o.success) == (True, True)


def test_drop_after_catch_is_a_hit_and_a_failure():
    catcher = _flags(60, range(30, 50))
    o = episode_outcome("sphere", catcher, np.zeros(60, bool), T, failures=("object_fell",))
    assert (o.hit, o.success, o.length, o.failures) == (True, False, 60, ("object_fell",))


def test_still_in_the_throwers_hand_at_the_end_is_no_success():
    both = _flags(T, range(40, T))
    o = episode_outcome("cube", both, both, T)
    assert (o.hit, o.success) == (True, False)


def test_short_episode_without_a_failure_diverged_no_success():
    o = episode_outcome("cube", _flags(50, range(10, 50)), np.zeros(50, bool), T)
    assert (o.hit, o.success) == (True, False)


def test_miss_never_touched():
    o = episode_outcome("cube", np.zeros(T, bool), np.zeros(T, bool), T)
    assert (o.hit, o.success) == (False, False)


def test_bad_episode_arrays_and_failure_names():
    with pytest.raises(ValueError, match="equal-length"):
        episode_outcome("cube", np.zeros(5, bool), np.zeros(4, bool), T)
    with pytest.raises(ValueError, match="equal-length"):
        episode_outcome("cube", np.zeros(0, bool), np.zeros(0, bool), T)
    with pytest.raises(ValueError, match="failures must be among"):
        episode_outcome("cube", np.zeros(5, bool), np.zeros(5, bool), T, failures=("boom",))


def test_summarise_rates_failures_and_unweighted_average():
    outcomes = [
        Outcome("cube", True, True, T),
        Outcome("cube", True, False, 40, ("object_fell",)),
        Outcome("cube", False, False, 30, ("out_of_view", "object_fell")),
        Outcome("cube", True, True, T),
        Outcome("sphere", False, False, 20, ("catcher_off_target",)),
        Outcome("sphere", True, False, 25, ("object_fell",)),
    ]
    table = summarise(outcomes, ["cube", "sphere"])
    assert table["cube"]["episodes"] == 4
    assert table["cube"]["hit_rate"] == pytest.approx(0.75)
    assert table["cube"]["success_rate"] == pytest.approx(0.5)
    assert table["cube"]["failures"] == dict.fromkeys(FAILURES, 0) | {"object_fell": 2, "out_of_view": 1}
    assert table["sphere"]["hit_rate"] == pytest.approx(0.5)
    assert table["sphere"]["success_rate"] == 0.0
    # The paper's avg.: the mean of the per-object rates, not of the pooled episodes.
    assert table["average"]["hit_rate"] == pytest.approx((0.75 + 0.5) / 2)
    assert table["average"]["success_rate"] == pytest.approx(0.25)
    assert table["average"]["failures"]["object_fell"] == 3
    assert table["average"]["episodes"] == 6


def test_summarise_names_an_object_without_episodes():
    with pytest.raises(ValueError, match="no episodes of object 'sphere'"):
        summarise([Outcome("cube", True, True, T)], ["cube", "sphere"])


def test_summarise_averages_human_figures_ignoring_nan():
    outcomes = [
        Outcome("cube", True, False, T, human={"jerk_rms": 10.0, "apex": np.nan}),
        Outcome("cube", True, False, T, human={"jerk_rms": 30.0, "apex": 0.2}),
    ]
    human = summarise(outcomes)["cube"]["human"]
    assert human == {"jerk_rms": pytest.approx(20.0), "apex": pytest.approx(0.2)}


def test_jerk_of_a_cubic_is_its_third_derivative():
    dt = 1 / 60
    t = np.arange(30) * dt
    q = np.stack([t**3, 2 * t**3, np.zeros_like(t)], axis=1)  # jerks 6, 12, 0
    assert jerk_rms(q, dt) == pytest.approx(np.sqrt((36 + 144 + 0) / 3), rel=1e-6)
    assert np.isnan(jerk_rms(q[:3], dt))
    with pytest.raises(ValueError, match="dt must be > 0"):
        jerk_rms(q, 0.0)


def test_apex_of_a_parabola_above_release():
    dt = 1 / 60
    t = np.arange(40) * dt
    z = 1.0 + 2.0 * t - 0.5 * 9.81 * t**2  # apex 2^2 / (2 g) above the start
    p = np.stack([t, np.zeros_like(t), z], axis=1)
    assert flight_apex(p, 0, 39) == pytest.approx(4 / (2 * 9.81), abs=2e-3)
    with pytest.raises(ValueError, match="release"):
        flight_apex(p, 10, 5)


def test_curvature_of_a_circle_and_a_line():
    dt = 1e-3
    theta = np.arange(200) * dt * 2.0  # 2 rad/s on a circle of radius 0.5
    circle = np.stack([0.5 * np.cos(theta), 0.5 * np.sin(theta), np.zeros_like(theta)], axis=1)
    assert path_curvature(circle, dt) == pytest.approx(2.0, rel=1e-3)
    line = np.stack([np.arange(50) * 0.01, np.zeros(50), np.zeros(50)], axis=1)
    assert path_curvature(line, dt) == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(path_curvature(line[:2], dt))


def test_throw_figures_window_and_release():
    dt = 1 / 60
    steps = 30
    q = np.zeros((steps, 7))
    t = np.arange(steps + 1) * dt
    p = np.stack([t, np.zeros_like(t), 1.0 + 1.5 * t - 0.5 * 9.81 * t**2], axis=1)
    thrower = _flags(steps, range(0, 5))  # held for steps 0..4: released at state 5
    catcher = _flags(steps, range(20, steps))  # first touch at step 20: the window is 20 steps
    assert throw_window(catcher) == 20
    figures = throw_figures(q, p, catcher, thrower, dt)
    assert figures["jerk_rms"] == 0.0
    expected_apex = p[5:21, 2].max() - p[5, 2]
    assert figures["apex"] == pytest.approx(expected_apex)
    assert figures["curvature"] > 0
    assert release_step(catcher, thrower) == 5
    # A touch of the thrower after the catch does not move the release; none before it: state 0.
    assert release_step(catcher, thrower | _flags(steps, [25])) == 5
    assert release_step(catcher, _flags(steps, [22])) == 0
    never = throw_figures(q, p, np.zeros(steps, bool), np.ones(steps, bool), dt)
    assert release_step(np.zeros(steps, bool), np.ones(steps, bool)) == steps
    assert np.isnan(never["apex"]) and np.isnan(never["curvature"])
