"""The default robot: structure, names, limits and actuators."""

import mujoco
import numpy as np
import pytest

from dydex.assets import robot_constants as C
from dydex.assets.robot import build_robot, human_pose


@pytest.fixture(scope="module")
def robot_model():
    spec = mujoco.MjSpec()
    robot = build_robot(spec)
    return robot, spec.compile()


def test_joint_and_actuator_counts(robot_model):
    robot, model = robot_model
    assert set(robot.sides) == {"right", "left"}
    for side in robot.sides.values():
        assert len(side.arm_joints) == 7
        assert len(side.hand_joints) == 11
        assert len(side.hand_actuated_joints) == 6
        assert len(side.actuators) == 13
        assert len(side.joints) == 13
        for name in side.arm_joints + side.hand_joints:
            assert model.joint(name).type == mujoco.mjtJoint.mjJNT_HINGE
    assert model.nu == 26
    assert model.njnt == 36
    # 5 passive joints per hand, each coupled by one joint equality.
    assert model.neq == 10
    assert np.all(model.eq_type == mujoco.mjtEq.mjEQ_JOINT)


def test_agents_map_to_sides(robot_model):
    robot, _ = robot_model
    assert robot.agent("thrower").side == "right"
    assert robot.agent("catcher").side == "left"
    with pytest.raises(ValueError, match="agent"):
        robot.agent("referee")


def test_arm_limits_inside_human_range(robot_model):
    robot, model = robot_model
    for side in robot.sides.values():
        for joint, name in zip(C.ARM_JOINTS, side.arm_joints, strict=True):
            lo, hi = model.jnt_range[model.joint(name).id]
            human_lo, human_hi = C.HUMAN_ARM_RANGES[joint]
            assert human_lo <= lo < hi <= human_hi, (name, lo, hi)
            assert model.jnt_limited[model.joint(name).id]
    # Radians, not degrees: the elbow flexes to 145 degrees.
    assert model.jnt_range[model.joint("right_elbow").id][1] == pytest.approx(np.deg2rad(145))


def test_actuator_types_and_force_limits(robot_model):
    robot, model = robot_model
    for side in robot.sides.values():
        for name in side.arm_actuators:
            act = model.actuator(name)
            # Velocity servo: gain kv on ctrl, bias -kv on joint velocity.
            assert act.biasprm[2] == pytest.approx(-act.gainprm[0])
            assert act.biasprm[1] == 0.0
            assert 10.0 <= act.forcerange[1] <= 100.0
            assert act.forcerange[0] == -act.forcerange[1]
        for name in side.hand_actuators:
            act = model.actuator(name)
            # Position servo: bias -kp on joint position.
            assert act.biasprm[1] == pytest.approx(-act.gainprm[0])
            assert act.forcerange[1] == pytest.approx(C.HAND_FORCE_LIMIT)
            joint_range = model.jnt_range[act.trnid[0]]
            np.testing.assert_allclose(act.ctrlrange, joint_range)


def test_mirrored_joint_axes(robot_model):
    """Positive abduction moves each arm laterally: the two shoulder-roll axes are mirror images."""
    _, model = robot_model
    right = model.jnt_axis[model.joint("right_shoulder_roll").id]
    left = model.jnt_axis[model.joint("left_shoulder_roll").id]
    np.testing.assert_allclose(right, [-1, 0, 0])
    np.testing.assert_allclose(left, [1, 0, 0])
    data = mujoco.MjData(model)
    for side in ("right", "left"):
        data.joint(f"{side}_shoulder_roll").qpos[0] = 0.5
    mujoco.mj_kinematics(model, data)
    assert data.body("right_forearm").xpos[1] < -C.SHOULDER_Y
    assert data.body("left_forearm").xpos[1] > C.SHOULDER_Y


def test_sites_camera_and_segment_masses(robot_model):
    robot, model = robot_model
    assert model.camera("head_rgb").id >= 0
    for side in robot.sides.values():
        assert model.site(side.palm_site).id >= 0
        assert model.geom(side.palm_geom).type == mujoco.mjtGeom.mjGEOM_BOX
        hand_mass = sum(model.body_mass[model.body(b).id] for b in side.hand_bodies)
        assert hand_mass == pytest.approx(C.HAND_MASS, rel=1e-6)
        assert model.body_mass[model.body(side.arm_bodies[0]).id] == pytest.approx(C.UPPER_ARM_MASS)


def test_ready_pose_holds_still_without_self_contact(robot_model):
    """Gravity-compensated velocity servos at zero command keep the ready pose for a whole episode."""
    robot, model = robot_model
    data = mujoco.MjData(model)
    pose = human_pose("right", "throw") | human_pose("left", "catch")
    for joint, value in pose.items():
        data.joint(joint).qpos[0] = value
    for side in robot.sides.values():
        for act in side.hand_actuators:
            data.ctrl[model.actuator(act).id] = pose[act]
    mujoco.mj_forward(model, data)
    start = {s.side: data.site(s.palm_site).xpos.copy() for s in robot.sides.values()}
    assert data.ncon == 0
    for _ in range(360):  # 3 s at 120 Hz
        mujoco.mj_step(model, data)
    for side in robot.sides.values():
        assert np.linalg.norm(data.site(side.palm_site).xpos - start[side.side]) < 0.03
    assert data.ncon == 0
    # Palms face up in the ready pose (palm normal is the site's x axis).
    for side in robot.sides.values():
        assert data.site(side.palm_site).xmat.reshape(3, 3)[2, 0] > 0.9
