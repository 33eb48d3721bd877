"""Trajectory maths of a human-like throw: minimum-jerk profiles, ballistic release, closest approach.

Minimum jerk (Flash & Hogan 1985) is the standard model of a human reaching movement: among all
motions from rest to rest in time T it minimises the integrated squared jerk, giving
    x(tau) = x0 + (x1 - x0) (10 tau^3 - 15 tau^4 + 6 tau^5),  tau = t / T in [0, 1],
with zero velocity and acceleration at both ends. With non-zero boundary velocities or
accelerations the minimiser is the quintic polynomial matching them (`quintic`).

Ballistics follows MuJoCo's semi-implicit Euler step (v <- v + h g, then x <- x + h v), not the
continuous parabola: after n steps of h seconds
    x_n = x_0 + v_0 n h - g h^2 n (n + 1) / 2      (g along -z),
which differs from x_0 + v_0 t - g t^2 / 2 by g h t / 2 (1.6 cm after 0.4 s at 120 Hz).

All positions are world frame, metres; times in seconds; arrays broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np

GRAVITY = 9.81
"""m/s^2, MuJoCo's default |g| (along -z)."""


def minimum_jerk(x0: np.ndarray, x1: np.ndarray, duration: float | np.ndarray, t: float | np.ndarray):
    """Rest-to-rest minimum-jerk profile from `x0` to `x1` in `duration` seconds, at time `t`.

    `t` is clipped to [0, duration]: before it the profile rests at `x0`, after it at `x1`.

    Args:
        x0, x1: start and end. Shape: (..., d), any unit (radians for joints, metres).
        duration: seconds, > 0. Shape: () or broadcastable to (...,).
        t: seconds since the start. Shape: () or broadcastable to (...,).
    Returns:
        position, velocity (unit/s), acceleration (unit/s^2). Each Shape: (..., d).
    """
    x0, x1 = np.asarray(x0, dtype=float), np.asarray(x1, dtype=float)
    duration = np.asarray(duration, dtype=float)[..., None]
    tau = np.clip(np.asarray(t, dtype=float)[..., None] / duration, 0.0, 1.0)
    delta = x1 - x0
    # x(tau) = x0 + delta (10 tau^3 - 15 tau^4 + 6 tau^5) and its time derivatives
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = 30 * tau**2 - 60 * tau**3 + 30 * tau**4
    dds = 60 * tau - 180 * tau**2 + 120 * tau**3
    return x0 + delta * s, delta * ds / duration, delta * dds / duration**2


PEAK_VELOCITY_FACTOR = 1.875
"""Peak speed of a rest-to-rest minimum-jerk motion over distance D in time T: 1.875 D / T, at tau = 1/2."""


def quintic(x0, v0, a0, x1, v1, a1, duration) -> np.ndarray:
    """Coefficients of the quintic x(t) = sum_k c_k t^k matching position, velocity and
    acceleration at t = 0 and t = duration (the minimum-jerk motion between those boundary states).

    Args:
        x0, v0, a0, x1, v1, a1: boundary states. Shape: (..., d) each (broadcast).
        duration: seconds, > 0. Shape: () or (...,).
    Returns:
        Coefficients c_0 .. c_5. Shape: (6, ..., d).
    """
    x0, v0, a0, x1, v1, a1 = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (x0, v0, a0, x1, v1, a1))
    )
    T = np.asarray(duration, dtype=float)
    if T.ndim:
        T = T[..., None]
    # Closed form of the 3x3 solve for c3, c4, c5 given c0 = x0, c1 = v0, c2 = a0 / 2.
    dx = x1 - x0 - v0 * T - 0.5 * a0 * T**2
    dv = v1 - v0 - a0 * T
    da = a1 - a0
    c3 = (20 * dx - 8 * dv * T + da * T**2) / (2 * T**3)
    c4 = (-30 * dx + 14 * dv * T - 2 * da * T**2) / (2 * T**4)
    c5 = (12 * dx - 6 * dv * T + da * T**2) / (2 * T**5)
    return np.stack([x0, v0, 0.5 * a0, c3, c4, c5])


def eval_quintic(coeffs: np.ndarray, t: float | np.ndarray):
    """Position, velocity and acceleration of a `quintic` at time `t` (seconds, not clipped).

    Args:
        coeffs: Shape: (6, ..., d).
        t: Shape: () or broadcastable to (...,).
    Returns:
        position, velocity, acceleration. Each Shape: (..., d).
    """
    t = np.asarray(t, dtype=float)
    if t.ndim:
        t = t[..., None]
    c = coeffs
    pos = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
    vel = c[1] + t * (2 * c[2] + t * (3 * c[3] + t * (4 * c[4] + t * 5 * c[5])))
    acc = 2 * c[2] + t * (6 * c[3] + t * (12 * c[4] + t * 20 * c[5]))
    return pos, vel, acc


def ballistic_velocity(
    p0: np.ndarray,
    p1: np.ndarray,
    flight_time: float | np.ndarray,
    dt: float | None = None,
    g: float = GRAVITY,
) -> np.ndarray:
    """Launch velocity that carries a free point from `p0` to `p1` in `flight_time` seconds.

    With `dt` (the physics step), exact for MuJoCo's semi-implicit Euler after n = flight_time / dt
    steps: v0 = (p1 - p0 + g_z dt^2 n (n + 1) / 2) / (n dt); n need not be an integer (the discrete
    parabola is then interpolated). Without `dt`, the continuous parabola: v0 = (p1 - p0) / T + g T / 2.

    Args:
        p0, p1: start and end, world frame, metres. Shape: (..., 3).
        flight_time: seconds, > 0. Shape: () or (...,).
        dt: physics timestep in seconds, or None for continuous time.
        g: gravity magnitude (m/s^2), along -z.
    Returns:
        Launch velocity, world frame, m/s. Shape: (..., 3).
    """
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    T = np.asarray(flight_time, dtype=float)
    v = (p1 - p0) / T[..., None]
    if dt is None:
        drop = 0.5 * g * T  # v_z offset of the continuous parabola
    else:
        n = T / dt
        drop = g * dt**2 * n * (n + 1) / 2 / T
    v[..., 2] += drop
    return v


def ballistic_position(
    p0: np.ndarray, v0: np.ndarray, t: float | np.ndarray, dt: float | None = None, g: float = GRAVITY
) -> np.ndarray:
    """Position of a free point launched at `p0` with `v0`, after `t` seconds (the inverse of
    `ballistic_velocity`; with `dt`, MuJoCo's semi-implicit Euler). Shape: (..., 3), metres."""
    p0, v0 = np.asarray(p0, dtype=float), np.asarray(v0, dtype=float)
    t = np.asarray(t, dtype=float)
    tt = t[..., None] if t.ndim else t
    out = p0 + v0 * tt
    drop = 0.5 * g * t**2 if dt is None else g * dt**2 * (t / dt) * (t / dt + 1) / 2
    out[..., 2] -= drop
    return out


def closest_approach(trajectory: np.ndarray, point: np.ndarray, valid: np.ndarray | None = None):
    """Closest distance of a sampled trajectory, taken as a polyline, to a point.

    Sampled at 60 Hz an object flying at 2.5 m/s moves 4 cm between samples; measuring on the
    segments (the chord of the parabola lies within g dt^2 / 8 = 0.3 mm of it) removes that error.

    Args:
        trajectory: positions, world frame, metres. Shape: (T, N, 3), T >= 1.
        point: Shape: (N, 3) or (3,).
        valid: which samples belong to the trajectory (a segment counts when both ends are valid).
            Shape: (T, N) bool; None: all.
    Returns:
        distance (metres, inf where no sample is valid), Shape: (N,); the index of the segment's
        (or sample's) start where it is reached, Shape: (N,) int; the closest point, Shape: (N, 3).
    """
    traj = np.asarray(trajectory, dtype=float)
    point = np.broadcast_to(np.asarray(point, dtype=float), traj.shape[1:])
    valid = np.ones(traj.shape[:2], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    # Sample distances cover T == 1 and the polyline's ends.
    dist = np.where(valid, np.linalg.norm(traj - point, axis=-1), np.inf)
    nearest = traj.copy()
    if traj.shape[0] > 1:
        a, b = traj[:-1], traj[1:]
        ab = b - a
        s = np.einsum("tnk,tnk->tn", point - a, ab) / np.maximum(np.einsum("tnk,tnk->tn", ab, ab), 1e-18)
        closest = a + np.clip(s, 0.0, 1.0)[..., None] * ab
        seg = np.where(valid[:-1] & valid[1:], np.linalg.norm(closest - point, axis=-1), np.inf)
        better = seg < dist[:-1]
        dist[:-1] = np.where(better, seg, dist[:-1])
        nearest[:-1] = np.where(better[..., None], closest, nearest[:-1])
    index = np.argmin(dist, axis=0)
    cols = np.arange(traj.shape[1])
    return dist[index, cols], index, nearest[index, cols]


def free_flight_closest_approach(
    p0: np.ndarray, v0: np.ndarray, point: np.ndarray, dt: float, steps: int, g: float = GRAVITY
):
    """Closest approach to `point` of the free flight that starts at (`p0`, `v0`).

    The flight is propagated with MuJoCo's semi-implicit Euler for `steps` steps of `dt` seconds
    (exactly what the simulator does to a free body without contacts or drag) and measured on
    the polyline of those states. This is where a throw was aimed, whatever it hit on the way.

    Args:
        p0, v0: launch state, world frame (m, m/s). Shape: (N, 3).
        point: Shape: (N, 3) or (3,).
    Returns:
        distance (m), Shape: (N,); the time after launch of the start of the step holding the
        closest point (s), Shape: (N,);
        the closest point, Shape: (N, 3).
    """
    p0, v0 = np.asarray(p0, dtype=float), np.asarray(v0, dtype=float)
    n = np.arange(steps + 1, dtype=float)[:, None, None]
    z = np.array([0.0, 0.0, 1.0])
    path = p0 + v0 * n * dt - z * (g * dt**2 * n * (n + 1) / 2)  # (steps + 1, N, 3)
    dist, index, nearest = closest_approach(path, point)
    return dist, index * dt, nearest
