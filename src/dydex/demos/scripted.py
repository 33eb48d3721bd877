"""A scripted human-like thrower: the default source of demonstrations (paper §III-B).

The paper teleoperates the right arm to toss the object to the left hand. No person is at every
user's machine, so dydex ships a scripted thrower that moves the way a person tosses underhand:

1. reaction: the arm rests in the grasp pose for a random delay;
2. wind-up: a rest-to-rest minimum-jerk back-swing from the grasp pose q_0 to q_b;
3. swing: a minimum-jerk forward swing that reaches the release pose q_r with the release joint
   velocity qdot_r and zero acceleration, the first half of a rest-to-rest minimum-jerk motion
   from q_b to q_b + 2 (q_r - q_b) (released at its peak speed, where humans release), so
   q_r - q_b = qdot_r T_swing / 1.875;
4. release: the fingers open (`release_lead` control steps before the release instant);
5. follow-through: a quintic that brakes the arm from (q_r, qdot_r) to rest, starting with a
   deceleration above g so that the palm leaves the object cleanly.

Release, solved per throw from ballistics. A point p fixed in the hand where the object's centre
sits is carried to p_r = p(q_r). The launch velocity v_b that carries a free object from p_r through
p_target in the flight time T_f follows MuJoCo's discrete integrator (`ballistic_velocity`).
The release joint velocity solves J_p(q_r) qdot_r = v_b (J_p: the 3x7 translational Jacobian of p
over the arm's joints) with the least weighted effort, minimising
qdot^T (W + mu J_r^T J_r) qdot (W: per-joint costs, J_r: the hand's rotational Jacobian, so the hand
turns little at release):
    qdot_r = M^-1 J_p^T (J_p M^-1 J_p^T)^-1 v_b,   M = W + mu J_r^T J_r.

Human-like variability (seeded): every throw samples its reaction delay, wind-up, swing and flight
times and the amplitude of the release pose; each is compensated by the ballistic solve, so the
throws differ in timing and arc but all aim at p_target.

Tracking. The arm is velocity-servoed at 60 Hz; the command closes the loop on joint positions:
    qdot_cmd(t_k) = (q_p(t_k + dt) - q_p(t_k)) / dt + k_p (q_p(t_k) - q(t_k)),
the profile's mean velocity over the coming control step plus a proportional correction.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import mujoco
import numpy as np

from dydex.demos.trajectory import PEAK_VELOCITY_FACTOR, ballistic_velocity, eval_quintic, quintic
from dydex.envs.handover import HandoverEnv

ARM_DOF = 7
HAND_DOF = 6


def _check_range(name: str, value: tuple[float, float], low: float = 0.0) -> None:
    if len(value) != 2 or value[0] > value[1] or value[0] < low:
        raise ValueError(f"ScriptedThrowerConfig.{name} must be a (low, high) pair with {low} <= low <= high, got {value}")


@dataclass(frozen=True)
class ScriptedThrowerConfig:
    """The scripted human-like thrower. Ranges are sampled uniformly, per throw."""

    reaction_delay: tuple[float, float] = (0.10, 0.30)
    """Seconds the arm rests in the grasp pose before the wind-up starts."""
    windup_duration: tuple[float, float] = (0.45, 0.65)
    """Seconds of the minimum-jerk back-swing."""
    swing_duration: tuple[float, float] = (0.20, 0.26)
    """Seconds of the forward swing, from rest at the back-swing pose to release."""
    flight_time: tuple[float, float] = (0.40, 0.46)
    """Seconds from release to the object's centre passing p_target (an underhand arc whose apex
    lies above the target)."""
    followthrough_duration: float = 0.30
    """Seconds of the follow-through, from release to rest."""
    brake_time: float = 0.03
    """Initial deceleration of the follow-through, as (release joint velocity) / brake_time; short
    enough that the palm decelerates faster than g and leaves the object."""
    release_offset: tuple[float, float, float, float, float, float, float] = (
        0.10,
        0.05,
        -0.10,
        0.15,
        0.0,
        0.0,
        0.0,
    )
    """Release pose minus grasp pose, radians, per arm joint (shoulder pitch, roll, yaw, elbow,
    wrist yaw, pitch, roll): the hand is a little higher and more medial when it lets go."""
    amplitude: tuple[float, float] = (0.8, 1.2)
    """Scale of `release_offset` per throw (trial-to-trial variability of the movement's extent)."""
    joint_cost: tuple[float, float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 4.0, 4.0, 4.0)
    """Effort weights W of the release-velocity solve: the wrist moves less than the shoulder and
    elbow, as in a human underhand toss."""
    rotation_cost: float = 0.1
    """mu: weight of the hand's angular speed at release (s^2 rad^-2 relative to `joint_cost`)."""
    palm_alignment: float = 1.0
    """How far the release pose turns the palm normal toward the launch direction (0: not at all,
    1: aligned)."""
    pose_cost: tuple[float, float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 0.2, 0.2, 0.2)
    """Per-joint weights W_pose of the deviation from the nominal release pose: the palm turns
    toward the throw mostly by forearm rotation and the wrist."""
    alignment_damping: float = 0.05
    """lambda: weight of staying near the nominal release pose against aligning the palm."""
    position_gain: float = 20.0
    """k_p, 1/s: correction of the commanded joint velocity by the joint-position tracking error."""
    release_lead: int = 1
    """Control steps before the release instant at which the fingers start to open."""
    open_hand: tuple[float, float, float, float, float, float] = (0.9, 0.0, 0.0, 0.0, 0.0, 0.0)
    """Hand joint targets after release, radians (thumb yaw, thumb pitch, index, middle, ring,
    little): fingers extended, the thumb kept in opposition so it does not sweep across the object."""
    max_speed_fraction: float = 0.9
    """Largest release joint speed as a fraction of each actuator's velocity limit; a faster
    solution is refused (the flight time is lengthened until it fits)."""

    def __post_init__(self) -> None:
        for name in ("reaction_delay", "windup_duration", "swing_duration", "flight_time", "amplitude"):
            _check_range(name, getattr(self, name))
        for name in ("windup_duration", "swing_duration", "flight_time"):
            if getattr(self, name)[0] <= 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be > 0 s, got {getattr(self, name)}")
        for name in ("followthrough_duration", "brake_time", "position_gain", "rotation_cost"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.followthrough_duration <= 0 or self.brake_time <= 0:
            raise ValueError(
                "ScriptedThrowerConfig.followthrough_duration and brake_time must be > 0 s, got "
                f"{self.followthrough_duration}, {self.brake_time}"
            )
        for name, size in (("release_offset", ARM_DOF), ("joint_cost", ARM_DOF), ("pose_cost", ARM_DOF), ("open_hand", HAND_DOF)):
            if len(getattr(self, name)) != size:
                raise ValueError(f"ScriptedThrowerConfig.{name} must have {size} entries, got {getattr(self, name)}")
        for name in ("joint_cost", "pose_cost"):
            if min(getattr(self, name)) <= 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.release_lead < 0:
            raise ValueError(f"ScriptedThrowerConfig.release_lead must be >= 0 steps, got {self.release_lead}")
        if not 0.0 < self.max_speed_fraction <= 1.0:
            raise ValueError(
                f"ScriptedThrowerConfig.max_speed_fraction must be in (0, 1], got {self.max_speed_fraction}"
            )

    @staticmethod
    def field_names() -> tuple[str, ...]:
        return tuple(f.name for f in fields(ScriptedThrowerConfig))


# Profile segments, in order: rest, wind-up, swing, follow-through; after the last, rest at q_f.
SEGMENTS = ("rest", "windup", "swing", "followthrough")


class ScriptedThrower:
    """Plans and tracks one human-like throw per episode for every env of a `HandoverEnv`.

    Call `act()` once before every `env.step`: it plans a throw for each env whose episode just
    started (episode_length 0) and returns the thrower's normalised action.

    Args:
        env: the batched env (its thrower side is driven; pair it with `env.hold_action()` for the
            catcher).
        cfg: the thrower's parameters.
        seed: seed of the variability generator.
    """

    def __init__(self, env: HandoverEnv, cfg: ScriptedThrowerConfig | None = None, seed: int = 0) -> None:
        self.env = env
        self.cfg = cfg or ScriptedThrowerConfig()
        self.rng = np.random.default_rng(seed)
        n = env.num_envs
        idx = env._idx["thrower"]
        self._arm_qpos = idx.qpos[:ARM_DOF]
        self._arm_dof = idx.qvel[:ARM_DOF]
        self._vmax = idx.ctrl_hi[idx.arm]
        lo, hi = idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]
        self._open_action = np.clip(2.0 * (np.asarray(self.cfg.open_hand) - lo) / (hi - lo) - 1.0, -1.0, 1.0)
        model = env.scene.model
        self._hand_body = int(model.site_bodyid[idx.palm_site])
        self._obj_body = env._obj_body
        self._jnt_range = np.array(
            [model.jnt_range[model.joint(j).id] for j in env.scene.robot.agent("thrower").arm_joints]
        )
        self._scratch = {id(g): mujoco.MjData(g.sim.model) for g in env._groups}
        self.dt = env.step_dt
        # Per env plan: segment start times (s), Shape: (n, 5); quintic coefficients, (n, 4, 6, 7).
        self.times = np.zeros((n, len(SEGMENTS) + 1))
        self.coeffs = np.zeros((n, len(SEGMENTS), 6, ARM_DOF))
        self.release_step = np.zeros(n, dtype=np.int64)
        self.release_pos = np.zeros((n, 3))
        self.release_vel = np.zeros((n, 3))
        self.release_qvel = np.zeros((n, ARM_DOF))
        self.flight_time = np.zeros(n)
        self.planned = np.zeros(n, dtype=bool)

    # ------------------------------------------------------------------ planning

    def plan(self, env_ids: np.ndarray) -> None:
        """Plan a throw from the current state of the given envs (at the start of their episodes)."""
        env = self.env
        env_ids = np.asarray(env_ids, dtype=np.int64)
        targets = env.target
        for g in env._groups:
            local = np.flatnonzero(np.isin(g.env_ids, env_ids))
            data = self._scratch[id(g)]
            for i in local:
                self._plan_one(int(g.env_ids[i]), g.sim.model, data, g.sim.qpos[i], targets[g.env_ids[i]])
        self.planned[env_ids] = True

    def _sample(self, name: str) -> float:
        lo, hi = getattr(self.cfg, name)
        return float(self.rng.uniform(lo, hi))

    def _plan_one(self, e: int, model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, target) -> None:
        cfg = self.cfg
        dt = self.dt
        h = model.opt.timestep
        delay = self._sample("reaction_delay")
        t_windup = self._sample("windup_duration")
        t_swing = self._sample("swing_duration")
        flight = self._sample("flight_time")
        amplitude = self._sample("amplitude")
        # Release on a control-step boundary: the arm's velocity is constant over a control step.
        t_release = np.ceil((delay + t_windup + t_swing) / dt - 1e-9) * dt
        delay = t_release - t_windup - t_swing

        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        hand_pos, hand_mat = data.xpos[self._hand_body].copy(), data.xmat[self._hand_body].reshape(3, 3).copy()
        # The object's centre in the hand frame: the point of the hand to launch.
        r_hand = hand_mat.T @ (data.xpos[self._obj_body] - hand_pos)
        q0 = qpos[self._arm_qpos].copy()
        q_nom = np.clip(q0 + amplitude * np.asarray(cfg.release_offset), *self._jnt_range.T)
        q_r, p_r, v_b, J_p, J_r = self._release_pose(model, data, q_nom, r_hand, target, flight, h)
        M_inv = np.linalg.inv(np.diag(cfg.joint_cost) + cfg.rotation_cost * J_r.T @ J_r)
        solve = M_inv @ J_p.T @ np.linalg.inv(J_p @ M_inv @ J_p.T)  # qdot_r = solve @ v_b
        # Lengthen the flight until the release speed fits the actuators (rarely needed).
        for _ in range(20):
            v_b = ballistic_velocity(p_r, target, flight, dt=h)
            qdot_r = solve @ v_b
            if np.all(np.abs(qdot_r) <= cfg.max_speed_fraction * self._vmax):
                break
            flight *= 1.05

        q_b = np.clip(q_r - qdot_r * t_swing / PEAK_VELOCITY_FACTOR, *self._jnt_range.T)
        brake = -qdot_r / cfg.brake_time
        t_ft = cfg.followthrough_duration
        q_f = np.clip(q_r + qdot_r * t_ft / 3.0, *self._jnt_range.T)
        zero = np.zeros(ARM_DOF)
        self.coeffs[e, 0] = quintic(q0, zero, zero, q0, zero, zero, 1.0)
        self.coeffs[e, 1] = quintic(q0, zero, zero, q_b, zero, zero, t_windup)  # minimum jerk, rest to rest
        self.coeffs[e, 2] = quintic(q_b, zero, zero, q_r, qdot_r, zero, t_swing)
        self.coeffs[e, 3] = quintic(q_r, qdot_r, brake, q_f, zero, zero, t_ft)
        self.times[e] = np.cumsum([0.0, delay, t_windup, t_swing, t_ft])
        self.release_step[e] = int(round(t_release / dt))
        self.release_pos[e] = p_r
        self.release_vel[e] = v_b
        self.release_qvel[e] = qdot_r
        self.flight_time[e] = flight

    def _point_kinematics(self, model, data, q_arm, r_hand):
        """Launch point, palm normal and their Jacobians over the arm joints at arm pose `q_arm`.

        Returns p (world, m), n (unit), J_p (3, 7), J_r (3, 7) (rotational, rad/s per rad/s).
        """
        data.qpos[self._arm_qpos] = q_arm
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mat = data.xmat[self._hand_body].reshape(3, 3)
        p = data.xpos[self._hand_body] + mat @ r_hand
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jac(model, data, jacp, jacr, p, self._hand_body)
        return p, mat[:, 0].copy(), jacp[:, self._arm_dof], jacr[:, self._arm_dof]

    def _release_pose(self, model, data, q_nom, r_hand, target, flight, h):
        """Release pose near `q_nom` whose palm normal points along the launch velocity.

        Damped Gauss-Newton on  |P J_r dq - s (n x d)|^2 + lambda |q + dq - q_nom|_W^2, with n the
        palm normal, d = v_b / |v_b| the launch direction and P = I - n n^T (a roll about the
        normal is free); s = `palm_alignment`. A palm facing the throw pushes the object along its
        normal while accelerating and lets go of it cleanly when braking.
        """
        cfg = self.cfg
        W = np.diag(cfg.pose_cost)
        q = q_nom.copy()
        for _ in range(8):
            p, n, J_p, J_r = self._point_kinematics(model, data, q, r_hand)
            v_b = ballistic_velocity(p, target, flight, dt=h)
            err = cfg.palm_alignment * np.cross(n, v_b / np.linalg.norm(v_b))
            A = (np.eye(3) - np.outer(n, n)) @ J_r
            lam = cfg.alignment_damping
            dq = np.linalg.solve(A.T @ A + lam * W, A.T @ err - lam * W @ (q - q_nom))
            q = np.clip(q + dq, *self._jnt_range.T)
        p, n, J_p, J_r = self._point_kinematics(model, data, q, r_hand)
        return q, p, ballistic_velocity(p, target, flight, dt=h), J_p, J_r

    # ------------------------------------------------------------------ tracking

    def profile(self, t: np.ndarray) -> np.ndarray:
        """Planned arm joint positions at per-env times `t` (s since the episode start).

        Shape: t (num_envs,) -> (num_envs, 7), radians.
        """
        t = np.asarray(t, dtype=float)
        seg = np.clip(np.sum(t[:, None] >= self.times[:, 1:-1], axis=1), 0, len(SEGMENTS) - 1)
        rows = np.arange(len(t))
        local = np.clip(t - self.times[rows, seg], 0.0, None)
        end = self.times[rows, seg + 1] - self.times[rows, seg]
        local = np.where(seg == len(SEGMENTS) - 1, np.minimum(local, end), local)
        coeffs = np.moveaxis(self.coeffs[rows, seg], 1, 0)  # (6, n, 7)
        pos, _, _ = eval_quintic(coeffs, local)
        return pos

    def act(self) -> np.ndarray:
        """The thrower's normalised action for the coming control step. Shape: (num_envs, 13)."""
        env = self.env
        fresh = np.flatnonzero((env.episode_length == 0) | ~self.planned)
        if fresh.size:
            self.plan(fresh)
        k = env.episode_length
        t = k * self.dt
        q = env._gather("qpos")[:, self._arm_qpos]
        now, nxt = self.profile(t), self.profile(t + self.dt)
        qdot = (nxt - now) / self.dt + self.cfg.position_gain * (now - q)
        action = env.hold_action()["thrower"]
        action[:, :ARM_DOF] = np.clip(qdot / self._vmax, -1.0, 1.0)
        release = k >= self.release_step - self.cfg.release_lead
        action[release, ARM_DOF:] = self._open_action
        return action
