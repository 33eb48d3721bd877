"""Kinematics of a point fixed in one hand over its arm's 7 joints: pose, Jacobian, IK, rate solve.

The scripted thrower plans in the hand's Cartesian space (the point is where the object's centre
sits in the palm) and maps the plan to joint angles here. Everything runs on a scratch `MjData`
of one object's model; the batched simulation is never touched.

Frames: positions and angular velocities in the world frame (metres, rad/s); the hand's frame is
its body frame (palm normal along its +x, fingers along -z, see `assets.hand`).
"""

from __future__ import annotations

import mujoco
import numpy as np


def rotation_error(R_des: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame, radians) that turns `R` onto `R_des`: R_des = exp([e]x) R."""
    q_des, q = np.zeros(4), np.zeros(4)
    mujoco.mju_mat2Quat(q_des, R_des.reshape(-1))
    mujoco.mju_mat2Quat(q, R.reshape(-1))
    local = np.zeros(3)
    mujoco.mju_subQuat(local, q_des, q)  # q * quat(local) = q_des: local is in R's frame
    return R @ local


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of `angle` radians about the unit `axis`. Shape: (3, 3)."""
    quat, mat = np.zeros(4), np.zeros(9)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, dtype=float), float(angle))
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


class HandPointKinematics:
    """A point fixed in a hand body, as a function of the arm's joint angles.

    Args:
        model: the compiled scene.
        hand_body: id of the hand body (the one carrying the palm site).
        arm_qpos, arm_dof: qpos and dof addresses of the 7 arm joints. Shape: (7,) each.
        joint_range: joint limits, radians. Shape: (7, 2).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        hand_body: int,
        arm_qpos: np.ndarray,
        arm_dof: np.ndarray,
        joint_range: np.ndarray,
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.hand_body = int(hand_body)
        self.arm_qpos = np.asarray(arm_qpos)
        self.arm_dof = np.asarray(arm_dof)
        self.lo, self.hi = np.asarray(joint_range, dtype=float).T
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def set_state(self, qpos: np.ndarray) -> None:
        """Load a full configuration (the other arm, the object); the arm's angles are overwritten later."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)

    def hand_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand body's position (m) and orientation (hand-to-world) at the loaded state."""
        d = self.data
        return d.xpos[self.hand_body].copy(), d.xmat[self.hand_body].reshape(3, 3).copy()

    def pose(self, q_arm: np.ndarray, r_hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position of the point `r_hand` (hand frame, m) and the hand's orientation at `q_arm`."""
        self.data.qpos[self.arm_qpos] = q_arm
        mujoco.mj_kinematics(self.model, self.data)
        pos, mat = self.hand_frame()
        return pos + mat @ r_hand, mat

    def jacobian(self, q_arm: np.ndarray, r_hand: np.ndarray) -> np.ndarray:
        """Stacked [translational; rotational] Jacobian of the point over the arm joints. Shape: (6, 7)."""
        p, _ = self.pose(q_arm, r_hand)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_jac(self.model, self.data, self._jacp, self._jacr, p, self.hand_body)
        return np.concatenate([self._jacp[:, self.arm_dof], self._jacr[:, self.arm_dof]])

    def ik(
        self,
        p_des: np.ndarray,
        R_des: np.ndarray,
        r_hand: np.ndarray,
        q_init: np.ndarray,
        iterations: int = 12,
        damping: float = 1e-3,
        tol: float = 1e-5,
    ) -> tuple[np.ndarray, float]:
        """Joint angles placing the point at `p_des` with the hand at orientation `R_des`.

        Damped least squares from `q_init` (dq = J^T (J J^T + damping^2 I)^-1 e, e = [dp; rotation
        error], metres and radians weighted alike), clipped to the joint limits after each step.
        Returns (q, position error in metres).
        """
        q = np.clip(np.asarray(q_init, dtype=float).copy(), self.lo, self.hi)
        err = np.inf
        for _ in range(iterations):
            p, R = self.pose(q, r_hand)
            e = np.concatenate([p_des - p, rotation_error(R_des, R)])
            err = float(np.linalg.norm(e[:3]))
            if err < tol and np.linalg.norm(e[3:]) < 10 * tol:
                break
            J = self.jacobian(q, r_hand)
            q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), e), self.lo, self.hi)
        p, _ = self.pose(q, r_hand)
        return q, float(np.linalg.norm(p_des - p))

    def rates(
        self, q_arm: np.ndarray, r_hand: np.ndarray, v: np.ndarray, omega: np.ndarray, cost: np.ndarray
    ) -> np.ndarray:
        """Joint velocities giving the point linear velocity `v` and the hand angular velocity `omega`.

        Weighted least-norm solution of J qdot = [v; omega]: qdot = W^-1 J^T (J W^-1 J^T)^-1 [v; omega],
        W = diag(cost) (7 joints, 6 constraints: one redundant direction, spent on the cheap joints).
        Shape: (7,), rad/s.
        """
        J = self.jacobian(q_arm, r_hand)
        W_inv = np.diag(1.0 / np.asarray(cost, dtype=float))
        return W_inv @ J.T @ np.linalg.solve(J @ W_inv @ J.T + 1e-9 * np.eye(6), np.concatenate([v, omega]))
