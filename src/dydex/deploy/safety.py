"""The runtime's safety rules: each a small named function of arrays, applied in `RULES` order.

Input guards (any one holds the pose: arms brought to rest, hands keeping their last targets):
    nonfinite_input      a joint reading, p_target or f holds NaN or Inf
    stale_input          the frame or the joint reading is older than its allowed age
    watchdog             no new frame for `watchdog_s`
Command rules (each returns the command it lets through and whether it changed it):
    joint_margin         within `joint_margin` of a joint limit, a velocity toward it is scaled by
                         (distance to the limit) / margin: zero at the limit, untouched away from it
    self_collision       an arm whose predicted pose (q + qdot_cmd * horizon) comes closer than
                         `clearance` to the torso, the head or the other arm, and closer than it is
                         now, is stopped (moving away stays allowed, so a near pose never locks up)
    velocity_limit       |qdot_cmd_j| <= velocity_scale * v_max_j
    acceleration_limit   |qdot_cmd_j - qdot_cmd_prev_j| <= a_max_j * dt, a_max_j = v_max_j / accel_time
    hand_range           each hand target inside its joint's range
The acceleration limit comes after the stops: a stop is as fast as the arm may decelerate.
Units: radians, rad/s, seconds, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GUARDS = ("nonfinite_input", "stale_input", "watchdog")
COMMAND_RULES = ("joint_margin", "self_collision", "velocity_limit", "acceleration_limit", "hand_range")
RULES = GUARDS + COMMAND_RULES
"""Every rule, in the order the runtime applies them; the keys of the intervention counts."""
TOLERANCE = 1e-9
"""A rule that moves a command by less than this (rad/s or rad) has not intervened."""


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the runtime's safety layer (module doc)."""

    joint_margin: float = 0.05
    """Distance (rad) from an arm joint's limit within which a velocity toward it is scaled down."""
    velocity_scale: float = 1.0
    """Allowed arm joint speed as a fraction of the actuator's v_max, in (0, 1]."""
    accel_time: float = 1.0 / 60.0
    """Seconds in which an arm joint may go from rest to v_max: a_max_j = v_max_j / accel_time."""
    clearance: float = 0.005
    """Smallest distance (m) a predicted arm pose may keep to the torso, the head or the other arm."""
    horizon: float = 0.05
    """Look-ahead (s) of the self-collision prediction q + qdot_cmd * horizon."""
    max_frame_age: float = 0.05
    """Oldest frame (s, by its capture time) the policy may act on."""
    max_joint_age: float = 0.05
    """Oldest joint reading (s) the policy may act on."""
    watchdog_s: float = 0.1
    """Longest time (s) without a new frame before the pose is held."""
    enforce: bool = True
    """Apply the command rules. False (shadow mode): they are evaluated and counted, the policy's
    command passes unchanged (the input guards still hold the pose): to measure a policy
    against the limits before trusting it with them."""

    def __post_init__(self) -> None:
        positive = ("accel_time", "horizon", "max_frame_age", "max_joint_age", "watchdog_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"SafetyConfig.{name} must be > 0 s, got {getattr(self, name)}")
        if not 0.0 < self.velocity_scale <= 1.0:
            raise ValueError(f"SafetyConfig.velocity_scale must be in (0, 1], got {self.velocity_scale}")
        for name in ("joint_margin", "clearance"):
            if getattr(self, name) < 0:
                raise ValueError(f"SafetyConfig.{name} must be >= 0, got {getattr(self, name)}")


# ------------------------------------------------------------------------------ input guards


def nonfinite_input(*arrays: np.ndarray | None) -> bool:
    """Any given array holds NaN or Inf (None entries are skipped)."""
    return any(a is not None and not np.all(np.isfinite(a)) for a in arrays)


def stale_input(t: float, frame_time: float | None, joint_time: float, cfg: SafetyConfig) -> bool:
    """The frame (if one came) or the joint reading is older than allowed at time `t`."""
    if not np.isfinite(joint_time) or t - joint_time > cfg.max_joint_age:
        return True
    return frame_time is not None and (not np.isfinite(frame_time) or t - frame_time > cfg.max_frame_age)


def watchdog(t: float, last_frame_time: float | None, cfg: SafetyConfig) -> bool:
    """No frame has been accepted for longer than `watchdog_s` (or none ever)."""
    return last_frame_time is None or t - last_frame_time > cfg.watchdog_s


# ------------------------------------------------------------------------------ command rules


def _changed(new: np.ndarray, old: np.ndarray) -> bool:
    return bool(np.any(np.abs(new - old) > TOLERANCE))


def joint_margin(
    v: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float
) -> tuple[np.ndarray, bool]:
    """Scale velocities toward a near limit: v_j * clip(d_j / margin, 0, 1), d_j the distance to
    the limit v_j moves toward. Shapes: (num_arm_joints,) each."""
    if margin <= 0:
        return v, False
    toward_hi, toward_lo = v > 0, v < 0
    scale = np.ones_like(v)
    scale[toward_hi] = np.clip((hi - q)[toward_hi] / margin, 0.0, 1.0)
    scale[toward_lo] = np.clip((q - lo)[toward_lo] / margin, 0.0, 1.0)
    out = v * scale
    return out, _changed(out, v)


def self_collision(v: np.ndarray, now: float, predicted: float, clearance: float) -> tuple[np.ndarray, bool]:
    """Stop an arm (all its velocities 0) whose predicted distance to the rest of the robot is
    below `clearance` and smaller than its distance now (m). v Shape: (num_arm_joints,)."""
    if predicted < clearance and predicted < now - 1e-6:
        out = np.zeros_like(v)
        return out, _changed(out, v)
    return v, False


def velocity_limit(v: np.ndarray, v_limit: np.ndarray) -> tuple[np.ndarray, bool]:
    """|v_j| <= v_limit_j. Shapes: (num_arm_joints,)."""
    out = np.clip(v, -v_limit, v_limit)
    return out, _changed(out, v)


def acceleration_limit(
    v: np.ndarray, v_prev: np.ndarray, a_max: np.ndarray, dt: float
) -> tuple[np.ndarray, bool]:
    """|v_j - v_prev_j| <= a_max_j * dt. Shapes: (num_arm_joints,)."""
    step = a_max * dt
    out = np.clip(v, v_prev - step, v_prev + step)
    return out, _changed(out, v)


def hand_range(
    target: np.ndarray, lo: np.ndarray, hi: np.ndarray, fallback: np.ndarray
) -> tuple[np.ndarray, bool]:
    """Hand position targets inside [lo_j, hi_j]; a non-finite target is replaced by `fallback`
    (the last target sent). Shapes: (num_hand_joints,)."""
    finite = np.isfinite(target)
    safe = np.where(finite, target, fallback)
    out = np.clip(safe, lo, hi)
    return out, bool(np.any(~finite)) or _changed(out, safe)
