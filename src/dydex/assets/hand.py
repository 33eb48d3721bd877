"""An Inspire-RH56-like hand built with `mujoco.MjSpec`: 11 joints, 6 actuated.

Hand frame (origin at the wrist joint): fingers along -z, palm normal along +x, thumb on the
lateral side (+y for the left hand, -y for the right).

Coupling: each passive distal joint follows its driver through a joint equality constraint,
`q_passive = ratio * q_driver`. The real hand couples them with rigid four-bar linkages, a
kinematic constraint; an equality models exactly that, while a tendon would add compliance and
act one-sidedly. The constraint is stiff (short `solref` time constant) but soft enough for a
stable 120 Hz step.
"""

from __future__ import annotations

import mujoco
import numpy as np

from dydex.assets import robot_constants as C


def _quat_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, dtype=float), angle)
    return quat


def _quat_from_to(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Shortest rotation taking unit vector `src` onto unit vector `dst`."""
    src = src / np.linalg.norm(src)
    dst = dst / np.linalg.norm(dst)
    axis = np.cross(src, dst)
    sin = np.linalg.norm(axis)
    if sin < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return _quat_axis_angle(axis / sin, float(np.arctan2(sin, np.dot(src, dst))))


def _add_phalanx(
    parent: mujoco.MjsBody,
    name: str,
    pos,
    length: float,
    radius: float,
    mass: float,
    joint_range: tuple[float, float],
    quat=(1.0, 0.0, 0.0, 0.0),
) -> mujoco.MjsBody:
    """A finger link along its local -z that flexes toward local +x."""
    body = parent.add_body(name=name, pos=list(pos), quat=list(quat), gravcomp=1.0)
    body.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0.0, -1.0, 0.0],
        range=list(joint_range),
        damping=C.HAND_DAMPING,
        armature=C.HAND_ARMATURE,
    )
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0.0, 0.0, -radius * 0.5, 0.0, 0.0, -length + radius],
        size=[radius, 0.0, 0.0],
        mass=mass,
        contype=C.COL_HAND,
        conaffinity=C.COL_STATIC | C.COL_ARM,
        rgba=[0.18, 0.18, 0.2, 1.0],
        friction=[1.2, 0.01, 0.001],
    )
    return body


def build_hand(spec: mujoco.MjSpec, palm: mujoco.MjsBody, side: str) -> dict[str, object]:
    """Add palm geometry, fingers, thumb, couplings and hand actuators under body `palm`.

    `palm` is the hand body (it holds the wrist pitch and roll joints). Returns the names:
    `hand_joints` (11), `hand_actuators` (6, same order as `C.HAND_ACTUATED`), `palm_site`,
    `palm_geom`, `hand_bodies`.
    """
    lat = C.LATERAL[side]
    px, py, pz = C.PALM_HALF
    palm_center = np.array([0.0, 0.0, -C.PALM_OFFSET_Z - pz])
    palm_geom = f"{side}_palm"
    palm.add_geom(
        name=palm_geom,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=palm_center.tolist(),
        size=[px, py, pz],
        mass=C.HAND_MASS * 0.6,
        contype=C.COL_HAND,
        conaffinity=C.COL_STATIC | C.COL_ARM,
        rgba=[0.25, 0.25, 0.28, 1.0],
        friction=[1.2, 0.01, 0.001],
    )
    # The palm site sits on the palm surface (the side fingers curl toward), at its centre.
    palm_site = f"{side}_palm_site"
    palm.add_site(
        name=palm_site,
        pos=(palm_center + np.array([px, 0.0, 0.0])).tolist(),
        size=[0.008, 0.0, 0.0],
        rgba=[1.0, 0.3, 0.1, 0.0],
    )

    # 40 % of the hand mass in the digits: 16 units (proximal phalanges count double, thumb base once).
    phalanx_mass = C.HAND_MASS * 0.4 / 16.0
    joints: list[str] = []
    finger_z = -C.PALM_OFFSET_Z - 2 * pz
    for finger, (y_frac, prox_len, dist_len) in C.FINGERS.items():
        prox = _add_phalanx(
            palm,
            f"{side}_{finger}",
            (0.0, lat * y_frac * py, finger_z),
            prox_len,
            C.FINGER_RADIUS,
            2 * phalanx_mass,
            C.HAND_RANGES[finger],
        )
        lo, hi = C.HAND_RANGES[finger]
        ratio = C.HAND_COUPLING[f"{finger}_distal"][1]
        _add_phalanx(
            prox,
            f"{side}_{finger}_distal",
            (0.0, 0.0, -prox_len),
            dist_len,
            C.FINGER_RADIUS * 0.92,
            phalanx_mass,
            (lo * ratio, hi * ratio),
        )
        joints += [f"{side}_{finger}", f"{side}_{finger}_distal"]

    # Thumb: the yaw joint swings it from beside the palm to in front of it (opposition); the
    # pitch joint flexes it toward the palm.
    bx, by, bz = C.THUMB_BASE
    thumb_base = palm.add_body(name=f"{side}_thumb_base", pos=[bx, lat * by, bz], gravcomp=1.0)
    thumb_base.add_joint(
        name=f"{side}_thumb_yaw",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0.0, 0.0, -lat],
        range=list(C.HAND_RANGES["thumb_yaw"]),
        damping=C.HAND_DAMPING,
        armature=C.HAND_ARMATURE,
    )
    thumb_base.add_geom(
        name=f"{side}_thumb_base",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[C.THUMB_RADIUS * 1.1, 0.0, 0.0],
        mass=phalanx_mass,
        contype=C.COL_HAND,
        conaffinity=C.COL_STATIC | C.COL_ARM,
        rgba=[0.18, 0.18, 0.2, 1.0],
    )
    # Resting thumb direction: lateral and toward the fingers, in the palm plane.
    a = C.THUMB_REST_ANGLE
    direction = np.array([0.0, lat * np.sin(a), -np.cos(a)])
    quat = _quat_from_to(np.array([0.0, 0.0, -1.0]), direction)
    thumb = _add_phalanx(
        thumb_base,
        f"{side}_thumb_pitch",
        (0.0, 0.0, 0.0),
        C.THUMB_PROXIMAL_LENGTH,
        C.THUMB_RADIUS,
        2 * phalanx_mass,
        C.HAND_RANGES["thumb_pitch"],
        quat=quat,
    )
    lo, hi = C.HAND_RANGES["thumb_pitch"]
    ratio = C.HAND_COUPLING["thumb_distal"][1]
    _add_phalanx(
        thumb,
        f"{side}_thumb_distal",
        (0.0, 0.0, -C.THUMB_PROXIMAL_LENGTH),
        C.THUMB_DISTAL_LENGTH,
        C.THUMB_RADIUS * 0.92,
        phalanx_mass,
        (lo * ratio, hi * ratio),
    )
    joints = [f"{side}_thumb_yaw", f"{side}_thumb_pitch", f"{side}_thumb_distal"] + joints

    for passive, (driver, ratio) in C.HAND_COUPLING.items():
        spec.add_equality(
            name=f"{side}_{passive}_coupling",
            type=mujoco.mjtEq.mjEQ_JOINT,
            name1=f"{side}_{passive}",
            name2=f"{side}_{driver}",
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
            data=[0.0, ratio, 0.0, 0.0, 0.0] + [0.0] * 7,
            solref=[0.01, 1.0],
        )

    actuators = []
    for act in C.HAND_ACTUATED:
        joint = f"{side}_{act}"
        actuator = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_position(kp=C.HAND_KP, kv=C.HAND_KV)
        actuator.ctrlrange = list(C.HAND_RANGES[act])
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.forcerange = [-C.HAND_FORCE_LIMIT, C.HAND_FORCE_LIMIT]
        actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuators.append(joint)

    order = {name: i for i, name in enumerate(C.HAND_JOINTS)}
    joints.sort(key=lambda j: order[j[len(side) + 1 :]])
    bodies = [palm.name] + [b.name for b in palm.find_all(mujoco.mjtObj.mjOBJ_BODY)]
    return {
        "hand_joints": tuple(joints),
        "hand_actuators": tuple(actuators),
        "palm_site": palm_site,
        "palm_geom": palm_geom,
        "hand_bodies": tuple(dict.fromkeys(bodies)),
    }
