"""The robot: a fixed torso with a head camera and two 7-DoF arms with dexterous hands.

`RobotSpec` names everything task code needs per side, so a different robot plugs in by
providing its own builder that returns one; task code never spells a joint name itself.
`build_robot` adds dydex's default procedural robot (adult human proportions, see
`robot_constants`) to an `mujoco.MjSpec`.

Gravity: every robot body has `gravcomp=1`. A real arm's low-level controller compensates its
own weight; without it a velocity servo sags under gravity at `tau_g / kv` rad/s. The object's
weight is not compensated: the arms feel what they hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from dydex.assets import robot_constants as C
from dydex.assets.hand import build_hand

AGENT_SIDES = {"thrower": "right", "catcher": "left"}


@dataclass(frozen=True)
class SideSpec:
    """Names of one arm and hand in the compiled model."""

    side: str
    """"right" or "left"."""
    arm_joints: tuple[str, ...]
    """7 arm joints, shoulder to wrist, in the order of the action's first 7 entries."""
    hand_joints: tuple[str, ...]
    """All 11 hand joints (6 actuated, 5 coupled)."""
    hand_actuated_joints: tuple[str, ...]
    """The 6 actuated hand joints, in the order of the action's last 6 entries."""
    arm_actuators: tuple[str, ...]
    """7 joint-velocity actuators, same order as `arm_joints`."""
    hand_actuators: tuple[str, ...]
    """6 joint-position actuators, same order as `hand_actuated_joints`."""
    palm_site: str
    """Site at the centre of the palm surface."""
    palm_geom: str
    """The palm's collision geom."""
    arm_bodies: tuple[str, ...]
    """Arm link bodies (upper arm, forearm); contacts of these with anything are unintended."""
    hand_bodies: tuple[str, ...]
    """Hand bodies (palm, fingers, thumb)."""

    @property
    def joints(self) -> tuple[str, ...]:
        """The 13 observed joints: 7 arm + 6 actuated hand (Eq. 2, `q^i`)."""
        return self.arm_joints + self.hand_actuated_joints

    @property
    def actuators(self) -> tuple[str, ...]:
        """The 13 actuators in action order (Eq. 1)."""
        return self.arm_actuators + self.hand_actuators


@dataclass(frozen=True)
class RobotSpec:
    """Names of the whole robot: one `SideSpec` per side, the head camera and the static bodies."""

    name: str
    sides: dict[str, SideSpec]
    camera: str
    """The head-mounted RGB camera."""
    static_bodies: tuple[str, ...]
    """Robot bodies fixed to the world (torso, head)."""

    def agent(self, agent: str) -> SideSpec:
        """The side an agent ("thrower" or "catcher") drives."""
        if agent not in AGENT_SIDES:
            raise ValueError(f"agent must be one of {tuple(AGENT_SIDES)}, got {agent!r}")
        return self.sides[AGENT_SIDES[agent]]


def _mirror_axis(axis: tuple[float, float, float], lat: float) -> list[float]:
    """Axis for one side from the left side's axis: mirroring y flips a rotation's x and z."""
    x, y, z = axis
    return [x * lat, y, z * lat]


# Joint axes for the left arm in the arm's hanging, palm-forward pose, each chosen so that a
# positive angle is flexion / abduction / internal rotation / pronation / ulnar deviation.
_LEFT_AXES = {
    "shoulder_pitch": (0.0, -1.0, 0.0),
    "shoulder_roll": (1.0, 0.0, 0.0),
    "shoulder_yaw": (0.0, 0.0, -1.0),
    "elbow": (0.0, -1.0, 0.0),
    "wrist_yaw": (0.0, 0.0, -1.0),
    "wrist_pitch": (0.0, -1.0, 0.0),
    "wrist_roll": (-1.0, 0.0, 0.0),
}


def _add_arm_joint(body: mujoco.MjsBody, side: str, joint: str) -> str:
    name = f"{side}_{joint}"
    body.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=_mirror_axis(_LEFT_AXES[joint], C.LATERAL[side]),
        range=list(C.ARM_RANGES[joint]),
        damping=C.ARM_DAMPING,
        armature=C.ARM_ARMATURE,
    )
    return name


def _build_arm(spec: mujoco.MjSpec, torso: mujoco.MjsBody, side: str) -> SideSpec:
    lat = C.LATERAL[side]
    arm_geom = {"contype": C.COL_ARM, "conaffinity": C.COL_STATIC | C.COL_ARM, "rgba": [0.75, 0.76, 0.8, 1]}
    upper = torso.add_body(
        name=f"{side}_upper_arm", pos=[0.0, lat * C.SHOULDER_Y, C.SHOULDER_Z], gravcomp=1.0
    )
    joints = [_add_arm_joint(upper, side, j) for j in C.ARM_JOINTS[:3]]
    upper.add_geom(
        name=f"{side}_upper_arm",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0, 0, -0.06, 0, 0, -C.UPPER_ARM_LENGTH + 0.03],
        size=[C.UPPER_ARM_RADIUS, 0, 0],
        mass=C.UPPER_ARM_MASS,
        **arm_geom,
    )
    forearm = upper.add_body(name=f"{side}_forearm", pos=[0, 0, -C.UPPER_ARM_LENGTH], gravcomp=1.0)
    joints += [_add_arm_joint(forearm, side, j) for j in C.ARM_JOINTS[3:5]]
    forearm.add_geom(
        name=f"{side}_forearm",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0, 0, -0.03, 0, 0, -C.FOREARM_LENGTH + 0.03],
        size=[C.FOREARM_RADIUS, 0, 0],
        mass=C.FOREARM_MASS,
        **arm_geom,
    )
    # The shoulder joint sits inside the torso's outline, as a human's does: the upper arm and
    # the torso never generate contacts (the torso is welded to the world, so MuJoCo's
    # parent-child filter does not apply to them).
    spec.add_exclude(bodyname1="torso", bodyname2=f"{side}_upper_arm")
    hand = forearm.add_body(name=f"{side}_hand", pos=[0, 0, -C.FOREARM_LENGTH], gravcomp=1.0)
    joints += [_add_arm_joint(hand, side, j) for j in C.ARM_JOINTS[5:]]
    names = build_hand(spec, hand, side)

    for joint in C.ARM_JOINTS:
        group = C.arm_group(joint)
        name = f"{side}_{joint}"
        actuator = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_velocity(kv=C.ARM_KV[group])
        vmax = C.ARM_MAX_VELOCITY[group]
        actuator.ctrlrange = [-vmax, vmax]
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.forcerange = [-C.ARM_FORCE_LIMIT[group], C.ARM_FORCE_LIMIT[group]]
        actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE

    return SideSpec(
        side=side,
        arm_joints=tuple(joints),
        hand_joints=names["hand_joints"],
        hand_actuated_joints=tuple(f"{side}_{j}" for j in C.HAND_ACTUATED),
        arm_actuators=tuple(f"{side}_{j}" for j in C.ARM_JOINTS),
        hand_actuators=names["hand_actuators"],
        palm_site=names["palm_site"],
        palm_geom=names["palm_geom"],
        arm_bodies=(f"{side}_upper_arm", f"{side}_forearm"),
        hand_bodies=names["hand_bodies"],
    )


def build_robot(spec: mujoco.MjSpec) -> RobotSpec:
    """Add the default robot to `spec` and return its names.

    World frame: z up, the robot faces +x, its left is +y; the torso is fixed to the world.
    Sets the spec's angle unit to radians (MjSpec's default is degrees).
    """
    spec.compiler.degree = False
    static = {"contype": C.COL_STATIC, "conaffinity": C.COL_ARM | C.COL_HAND, "rgba": [0.6, 0.62, 0.66, 1]}
    torso = spec.worldbody.add_body(name="torso", pos=[0.0, 0.0, 0.0])
    chest_top = C.SHOULDER_Z + 0.02
    cx, cy, cz = C.CHEST_HALF
    torso.add_geom(
        name="torso",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[-0.02, 0.0, chest_top - cz],
        size=[cx, cy, cz],
        **static,
    )
    wx, wy, wz = C.WAIST_HALF
    torso.add_geom(
        name="waist",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[-0.03, 0.0, chest_top - 2 * cz - wz],
        size=[wx, wy, wz],
        **static,
    )
    torso.add_geom(
        name="pelvis",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[-0.03, -C.PELVIS_HALF_WIDTH, C.PELVIS_Z, -0.03, C.PELVIS_HALF_WIDTH, C.PELVIS_Z],
        size=[C.PELVIS_RADIUS, 0, 0],
        **static,
    )
    torso.add_geom(
        name="shoulders",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[-0.02, -C.SHOULDER_Y + 0.04, C.SHOULDER_Z, -0.02, C.SHOULDER_Y - 0.04, C.SHOULDER_Z],
        size=[0.06, 0, 0],
        **static,
    )
    torso.add_geom(
        name="neck",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[-0.01, 0, C.SHOULDER_Z, -0.01, 0, C.HEAD_CENTER[2] - 0.06],
        size=[0.045, 0, 0],
        **static,
    )
    head = torso.add_body(name="head", pos=list(C.HEAD_CENTER))
    head.add_geom(name="head", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[C.HEAD_RADIUS, 0, 0], **static)
    # MuJoCo cameras look along their local -z with +y up. Tilt about the world y axis so the
    # optical axis points forward and down by CAMERA_PITCH.
    cam_pos = np.asarray(C.CAMERA_POS) - np.asarray(C.HEAD_CENTER)
    look = np.array([np.cos(C.CAMERA_PITCH), 0.0, -np.sin(C.CAMERA_PITCH)])
    zaxis = -look
    xaxis = np.array([0.0, -1.0, 0.0])
    yaxis = np.cross(zaxis, xaxis)
    mat = np.stack([xaxis, yaxis, zaxis], axis=1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.flatten())
    head.add_camera(
        name="head_rgb",
        pos=cam_pos.tolist(),
        quat=quat.tolist(),
        fovy=C.CAMERA_FOVY,
        resolution=list(C.CAMERA_RESOLUTION),
    )

    sides = {side: _build_arm(spec, torso, side) for side in C.SIDES}
    return RobotSpec(name="dydex_humanoid", sides=sides, camera="head_rgb", static_bodies=("torso", "head"))


def human_pose(side: str, role: str) -> dict[str, float]:
    """A human-like ready pose (radians) for one side: forearm forward, palm up, in front of the chest.

    `role` "throw" holds the hand a little lower and more medial (ready for an underhand toss),
    "catch" a little higher, open toward the incoming object.
    """
    if role not in ("throw", "catch"):
        raise ValueError(f"role must be 'throw' or 'catch', got {role!r}")
    arm = {
        "shoulder_pitch": 0.35,
        "shoulder_roll": 0.12,
        "shoulder_yaw": 0.25,
        "elbow": 1.25,
        # Supinated and extended a little: the palm tilts toward the thumb and the fingertips, so a
        # resting object settles against the curled fingers and the thumb.
        "wrist_yaw": -0.3,
        "wrist_pitch": -0.2,
        "wrist_roll": 0.0,
    }
    hand = {
        "thumb_yaw": 0.9,
        "thumb_pitch": 0.15,
        "index": 0.35,
        "middle": 0.35,
        "ring": 0.35,
        "little": 0.35,
    }
    if role == "catch":
        # The wrist keeps the throw pose's tilt: with it, an object resting on the palm and gripped
        # (the grasp's finger targets) stays for a whole episode for all 9 training objects (4 of 9
        # with the wrist straight, wrist_yaw 0, wrist_pitch -0.05), with and without randomisation.
        arm.update(shoulder_pitch=0.45, elbow=1.15, shoulder_yaw=0.15)
        hand.update(index=0.2, middle=0.2, ring=0.2, little=0.2, thumb_pitch=0.0)
    pose = {f"{side}_{k}": v for k, v in arm.items()}
    pose.update({f"{side}_{k}": v for k, v in hand.items()})
    for passive, (driver, ratio) in C.HAND_COUPLING.items():
        pose[f"{side}_{passive}"] = ratio * hand[driver]
    return pose


def grip_targets(side: str) -> dict[str, float]:
    """Hand position targets (radians) of the thrower's initial grasp: fingers and thumb curled
    into a cup around the object resting on the palm.

    For most objects the palm carries the weight and the curled fingers and thumb keep it from
    rolling off; they reach their targets with little or no squeezing force (a cradle, not a
    pinch), which is what an underhand toss starts from.
    """
    targets = {"thumb_yaw": 0.9, "thumb_pitch": 0.3, "index": 1.0, "middle": 1.0, "ring": 1.0, "little": 1.0}
    return {f"{side}_{k}": v for k, v in targets.items()}
