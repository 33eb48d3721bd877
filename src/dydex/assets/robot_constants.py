"""Dimensions, limits and gains of dydex's default robot, an upper body of adult human proportions.

Every number here has a unit in its name or comment (metres, kilograms, radians, newton-metres).
Body-segment lengths and masses follow adult-male anthropometry (a 1.75 m, 75 kg person: upper arm
0.29 m / 2.1 kg, forearm 0.26 m / 1.2 kg, Winter's segment tables); the hand follows the
Inspire RH56 (a human-sized hand of 0.5 kg, 6 actuators, linkage-coupled distal joints).

Joint sign convention, the same for both sides: positive = flexion (pitch), abduction (shoulder
roll), internal rotation (shoulder yaw), pronation (wrist yaw), palmar flexion (wrist pitch),
ulnar deviation (wrist roll). The builder mirrors the axes so this holds on the left and right.
"""

from __future__ import annotations

import math

DEG = math.pi / 180.0

SIDES = ("right", "left")
# Lateral direction of each side in the world frame (robot faces +x, +y is its left).
LATERAL = {"right": -1.0, "left": 1.0}

# --- Torso and head (world frame, metres). The torso is fixed: the task is upper-body only.
PELVIS_Z = 0.95
SHOULDER_Z = 1.43
SHOULDER_Y = 0.19
CHEST_HALF = (0.11, 0.16, 0.12)  # half depth, half width, half height of the chest box (top at the shoulders)
# The waist is narrower than the chest, as a person's is: room for the elbows and forearms when
# the hands work in front of the body.
WAIST_HALF = (0.095, 0.115, 0.14)
PELVIS_RADIUS = 0.09
PELVIS_HALF_WIDTH = 0.10
HEAD_CENTER = (0.0, 0.0, 1.62)
HEAD_RADIUS = 0.10
CAMERA_POS = (0.09, 0.0, 1.64)  # between the eyes
CAMERA_PITCH = 45.0 * DEG  # look down below the horizon at the space in front of the chest
CAMERA_FOVY = 78.0  # degrees; sees both palms and arcs up to ~0.4 m above them
CAMERA_RESOLUTION = (96, 96)  # default head-camera image (width, height)

# --- Arm segments.
UPPER_ARM_LENGTH = 0.29
UPPER_ARM_RADIUS = 0.045
UPPER_ARM_MASS = 2.1
FOREARM_LENGTH = 0.26
FOREARM_RADIUS = 0.035
FOREARM_MASS = 1.2

ARM_JOINTS = (
    "shoulder_pitch",
    "shoulder_roll",
    "shoulder_yaw",
    "elbow",
    "wrist_yaw",
    "wrist_pitch",
    "wrist_roll",
)

# Model limits (radians), each inside the normal human range of motion below.
ARM_RANGES = {
    "shoulder_pitch": (-50 * DEG, 170 * DEG),
    "shoulder_roll": (-30 * DEG, 160 * DEG),
    "shoulder_yaw": (-80 * DEG, 65 * DEG),
    "elbow": (0.0, 145 * DEG),
    "wrist_yaw": (-80 * DEG, 80 * DEG),
    "wrist_pitch": (-65 * DEG, 75 * DEG),
    "wrist_roll": (-20 * DEG, 30 * DEG),
}
# Normal human range of motion (AAOS, Greene & Heckman 1994), radians, same sign convention:
# shoulder extension 60 / flexion 180, adduction 50 / abduction 180, external rotation 90 /
# internal 70, elbow 0-150, supination 80 / pronation 80, wrist extension 70 / flexion 80,
# radial deviation 20 / ulnar 30.
HUMAN_ARM_RANGES = {
    "shoulder_pitch": (-60 * DEG, 180 * DEG),
    "shoulder_roll": (-50 * DEG, 180 * DEG),
    "shoulder_yaw": (-90 * DEG, 70 * DEG),
    "elbow": (0.0, 150 * DEG),
    "wrist_yaw": (-80 * DEG, 80 * DEG),
    "wrist_pitch": (-70 * DEG, 80 * DEG),
    "wrist_roll": (-20 * DEG, 30 * DEG),
}

# Velocity servos (Eq. 1: the arm tracks joint-velocity targets). Torque = kv (qdot_d - qdot),
# clipped to the force limit; limits are at the level of human isometric strength and of
# collaborative arms of this size (shoulder ~80 N m, elbow ~60 N m, wrist ~15 N m).
ARM_KV = {"shoulder": 80.0, "elbow": 50.0, "wrist": 8.0}  # N m s / rad
ARM_FORCE_LIMIT = {"shoulder": 80.0, "elbow": 60.0, "wrist": 15.0}  # N m
ARM_MAX_VELOCITY = {"shoulder": 8.0, "elbow": 10.0, "wrist": 12.0}  # rad/s, actuator ctrlrange
ARM_DAMPING = 0.5  # N m s / rad, passive joint damping
ARM_ARMATURE = 0.02  # kg m^2, reflected rotor inertia


def arm_group(joint: str) -> str:
    """Which gain group ("shoulder", "elbow", "wrist") an arm joint belongs to."""
    return joint.split("_")[0]


# --- Hand (Inspire RH56-like). Hand frame: origin at the wrist joint, fingers along -z,
# palm normal along +x, the thumb on the lateral side.
HAND_MASS = 0.5
PALM_HALF = (0.014, 0.043, 0.048)  # half thickness, half width, half length
PALM_OFFSET_Z = 0.012  # gap between the wrist joint and the palm's proximal edge
FINGER_RADIUS = 0.0085
# name: (medial-lateral offset as a fraction of the palm half width, proximal length, distal length)
FINGERS = {
    "index": (0.68, 0.050, 0.040),
    "middle": (0.23, 0.054, 0.043),
    "ring": (-0.23, 0.051, 0.040),
    "little": (-0.68, 0.041, 0.033),
}
THUMB_BASE = (0.008, 0.040, -0.030)  # in the hand frame, lateral component signed per side
THUMB_REST_ANGLE = 55 * DEG  # angle between the resting thumb and the finger direction
THUMB_PROXIMAL_LENGTH = 0.040
THUMB_DISTAL_LENGTH = 0.030
THUMB_RADIUS = 0.0095

# The 11 hand joints; the 6 actuated ones drive the 5 passive ones through linkages.
HAND_ACTUATED = ("thumb_yaw", "thumb_pitch", "index", "middle", "ring", "little")
HAND_JOINTS = (
    "thumb_yaw",
    "thumb_pitch",
    "thumb_distal",
    "index",
    "index_distal",
    "middle",
    "middle_distal",
    "ring",
    "ring_distal",
    "little",
    "little_distal",
)
HAND_RANGES = {
    "thumb_yaw": (0.0, 75 * DEG),
    "thumb_pitch": (0.0, 35 * DEG),
    "index": (0.0, 92 * DEG),
    "middle": (0.0, 92 * DEG),
    "ring": (0.0, 92 * DEG),
    "little": (0.0, 92 * DEG),
}
# Passive joint = ratio x its driver (the RH56's four-bar linkages are close to linear).
HAND_COUPLING = {
    "thumb_distal": ("thumb_pitch", 1.3),
    "index_distal": ("index", 1.1),
    "middle_distal": ("middle", 1.1),
    "ring_distal": ("ring", 1.1),
    "little_distal": ("little", 1.1),
}
# Position servos (Eq. 1: the hand tracks joint-position targets). RH56 fingertip forces are
# ~10 N over ~5 cm lever arms: ~0.5 N m; the limit leaves margin to hold a caught object.
HAND_KP = 4.0  # N m / rad
HAND_KV = 0.08  # N m s / rad
HAND_FORCE_LIMIT = 2.0  # N m
HAND_DAMPING = 0.02
HAND_ARMATURE = 0.001

# --- Collision groups (contype / conaffinity bits). Static world, arms, hands, object.
COL_STATIC, COL_ARM, COL_HAND, COL_OBJECT = 1, 2, 4, 8
