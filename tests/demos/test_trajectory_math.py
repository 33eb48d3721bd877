"""Minimum-jerk and quintic profiles, the discrete ballistic solve in MuJoCo, closest approach."""

import mujoco
import numpy as np
import pytest

from dydex.demos.trajectory import (
    GRAVITY,
    PEAK_VELOCITY_FACTOR,
    ballistic_position,
    ballistic_velocity,
    closest_approach,
    eval_quintic,
    free_flight_closest_approach,
    minimum_jerk,
    quintic,
)

H = 1.0 / 120.0

BALL_XML = f"""
<mujoco>
  <option timestep="{H}" integrator="implicitfast"/>
  <worldbody>
    <body name="ball" pos="0 0 1">
      <freejoint/>
      <geom type="sphere" size="0.03" mass="0.1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_minimum_jerk_boundary_conditions_and_peak():
    x0, x1, T = np.array([0.2, -1.0]), np.array([1.4, 0.5]), 0.6
    for t, x in ((0.0, x0), (T, x1)):
        p, v, a = minimum_jerk(x0, x1, T, t)
        np.testing.assert_allclose(p, x, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
    p, v, a = minimum_jerk(x0, x1, T, T / 2)
    np.testing.assert_allclose(p, (x0 + x1) / 2, atol=1e-12)  # symmetric
    np.testing.assert_allclose(v, PEAK_VELOCITY_FACTOR * (x1 - x0) / T, rtol=1e-12)  # 1.875 D / T
    np.testing.assert_allclose(a, 0.0, atol=1e-9)
    # clipped outside [0, T]; derivatives match finite differences inside
    np.testing.assert_allclose(minimum_jerk(x0, x1, T, -1.0)[0], x0)
    np.testing.assert_allclose(minimum_jerk(x0, x1, T, 2 * T)[0], x1)
    t, eps = 0.17, 1e-6
    fd = (minimum_jerk(x0, x1, T, t + eps)[0] - minimum_jerk(x0, x1, T, t - eps)[0]) / (2 * eps)
    np.testing.assert_allclose(fd, minimum_jerk(x0, x1, T, t)[1], rtol=1e-6)


def test_quintic_matches_all_six_boundary_values_and_reduces_to_minimum_jerk():
    rng = np.random.default_rng(0)
    b = [rng.normal(size=(4, 7)) for _ in range(6)]
    T = np.array([0.3, 0.5, 0.7, 1.1])
    c = quintic(*b, T)
    for t, (ix, iv, ia) in ((0.0, (0, 1, 2)), (T, (3, 4, 5))):
        p, v, a = eval_quintic(c, t)
        np.testing.assert_allclose(p, b[ix], atol=1e-12)
        np.testing.assert_allclose(v, b[iv], atol=1e-12)
        np.testing.assert_allclose(a, b[ia], atol=1e-10)
    zero = np.zeros((4, 7))
    c0 = quintic(b[0], zero, zero, b[3], zero, zero, T)
    for got, want in zip(eval_quintic(c0, 0.37 * T), minimum_jerk(b[0], b[3], T, 0.37 * T), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-10)
    # The swing of the scripted thrower: the half minimum-jerk reaching qdot at zero acceleration.
    qb, qdot, Ts = np.array([0.1]), np.array([2.0]), 0.2
    qs = qb + qdot * Ts / PEAK_VELOCITY_FACTOR
    half = quintic(qb, 0.0, 0.0, qs, qdot, 0.0, Ts)
    np.testing.assert_allclose(
        eval_quintic(half, 0.3 * Ts)[0], minimum_jerk(qb, 2 * qs - qb, 2 * Ts, 0.3 * Ts)[0]
    )


@pytest.mark.parametrize("steps", [36, 43, 54])
def test_ballistic_solve_lands_on_target_in_mujoco(steps):
    """x_n = x_0 + v_0 n h - g h^2 n (n + 1) / 2: the discrete solve is exact to rounding."""
    model = mujoco.MjModel.from_xml_string(BALL_XML)
    data = mujoco.MjData(model)
    p0, target = np.array([0.42, -0.16, 1.25]), np.array([0.44, 0.15, 1.22])
    v0 = ballistic_velocity(p0, target, steps * H, dt=H)
    data.qpos[:3] = p0
    data.qvel[:3] = v0
    for _ in range(steps):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos[:3], target, atol=1e-9)
    np.testing.assert_allclose(ballistic_position(p0, v0, steps * H, dt=H), target, atol=1e-12)
    # The continuous parabola misses by g h T / 2 along z (1.6 cm after 0.4 s).
    data.qpos[:3], data.qvel[:3], data.qvel[3:] = p0, ballistic_velocity(p0, target, steps * H), 0.0
    for _ in range(steps):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos[2] - target[2], -GRAVITY * H * steps * H / 2, rtol=1e-6)


def test_closest_approach_on_segments_and_free_flight():
    # A straight path sampled coarsely passes 5 cm from the point between two samples.
    path = np.array([[x, 0.05, 0.0] for x in (-0.3, -0.1, 0.1, 0.3)])[:, None]
    dist, index, point = closest_approach(path, np.zeros((1, 3)))
    assert dist[0] == pytest.approx(0.05)
    assert index[0] == 1
    np.testing.assert_allclose(point[0], [0.0, 0.05, 0.0], atol=1e-12)
    valid = np.array([[True], [True], [False], [False]])
    assert closest_approach(path, np.zeros((1, 3)), valid)[0][0] == pytest.approx(np.hypot(0.1, 0.05))
    # A free flight aimed at a point passes through it.
    p0, target = np.array([[0.4, -0.1, 1.3]]), np.array([[0.45, 0.15, 1.2]])
    v0 = ballistic_velocity(p0, target, 40 * H, dt=H)
    d, t, _ = free_flight_closest_approach(p0, v0, target, H, 80)
    assert d[0] < 1e-9
    assert abs(t[0] - 40 * H) <= H + 1e-12  # the start of the segment holding the closest point
