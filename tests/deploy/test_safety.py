"""Each safety rule against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from dydex.deploy import safety as S


def test_joint_margin_scales_velocities_toward_a_near_limit_to_zero():
    lo, hi = np.array([-1.0, -1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0, 1.0])
    q = np.array([0.98, 0.98, -0.99, 1.2])  # 0.02 from hi, 0.02 from hi, 0.01 from lo, 0.2 past hi
    v = np.array([2.0, -2.0, -3.0, 1.0])
    out, hit = S.joint_margin(v, q, lo, hi, margin=0.05)
    # toward hi at 0.02 of 0.05: x0.4; away from the limit: untouched; toward lo at 0.01: x0.2; past: 0
    np.testing.assert_allclose(out, [0.8, -2.0, -0.6, 0.0])
    assert hit
    far, hit = S.joint_margin(v, np.zeros(4), lo, hi, margin=0.05)
    np.testing.assert_array_equal(far, v)
    assert not hit


def test_velocity_limit_clips_each_joint():
    out, hit = S.velocity_limit(np.array([9.0, -11.0, 3.0]), np.array([8.0, 10.0, 12.0]))
    np.testing.assert_array_equal(out, [8.0, -10.0, 3.0])
    assert hit
    assert not S.velocity_limit(np.array([1.0]), np.array([8.0]))[1]


def test_acceleration_limit_bounds_the_step_change():
    # a_max 120 rad/s^2 at dt 1/60: at most 2 rad/s from the previous command
    out, hit = S.acceleration_limit(
        np.array([5.0, -5.0, 0.5]), np.array([0.0, 0.0, 0.0]), np.full(3, 120.0), 1 / 60
    )
    np.testing.assert_allclose(out, [2.0, -2.0, 0.5])
    assert hit


def test_self_collision_stops_an_arm_moving_closer_and_lets_it_move_away():
    v = np.array([1.0, -2.0])
    stopped, hit = S.self_collision(v, now=0.02, predicted=0.001, clearance=0.005)
    np.testing.assert_array_equal(stopped, [0.0, 0.0])
    assert hit
    away, hit = S.self_collision(v, now=-0.003, predicted=0.001, clearance=0.005)
    np.testing.assert_array_equal(away, v)
    assert not hit
    clear, hit = S.self_collision(v, now=0.3, predicted=0.2, clearance=0.005)
    assert not hit


def test_hand_range_clips_and_replaces_nonfinite_targets():
    lo, hi, last = np.zeros(3), np.ones(3), np.array([0.5, 0.5, 0.5])
    out, hit = S.hand_range(np.array([-0.2, np.nan, 0.7]), lo, hi, last)
    np.testing.assert_allclose(out, [0.0, 0.5, 0.7])
    assert hit
    assert not S.hand_range(np.array([0.1, 0.2, 0.3]), lo, hi, last)[1]


def test_input_guards():
    cfg = S.SafetyConfig(max_frame_age=0.05, max_joint_age=0.05, watchdog_s=0.1)
    assert S.nonfinite_input(np.zeros(3), np.array([0.0, np.nan]))
    assert S.nonfinite_input(np.array([np.inf]))
    assert not S.nonfinite_input(np.zeros(3), None)
    assert not S.stale_input(1.0, 0.97, 1.0, cfg)
    assert S.stale_input(1.0, 0.94, 1.0, cfg)  # a 60 ms old frame
    assert S.stale_input(1.0, None, 0.9, cfg)  # a 100 ms old joint reading
    assert not S.stale_input(1.0, None, 1.0, cfg)  # no frame this step is not stale
    assert S.watchdog(1.0, None, cfg)
    assert S.watchdog(1.0, 0.85, cfg)
    assert not S.watchdog(1.0, 0.95, cfg)


@pytest.mark.parametrize(
    "field, value", [("accel_time", 0.0), ("velocity_scale", 1.5), ("clearance", -0.1), ("watchdog_s", -1.0)]
)
def test_bad_limits_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"SafetyConfig.{field}"):
        S.SafetyConfig(**{field: value})
