"""A privileged scripted catcher: intercept, "give" with the object, grip, brake, hold.

It reads the object's true position and velocity (`PrivilegedState`), so it is a baseline and a
teacher, never a policy. Per control step, for every env:

1. ready: until the thrower lets go, the palm holds the pose it had at reset;
2. intercept: predict where the object's centre crosses the catch height z_c on the way down,
       z(t) = z_0 + v_z t - g t^2 / 2 = z_c  (the later root),
   and re-plan a minimum-jerk (quintic) palm path from the palm's *measured* position, velocity
   and the previous plan's acceleration to the point under the crossing, arriving `arrive_early`
   before the object (the arm filter's lag) and never planned over less than `min_plan_time`,
   with a fraction of the object's velocity there (`give`): the hand moves with the object, so the
   impact is cushioned instead of bounced;
3. grip: the fingers close `close_lead` seconds before the predicted contact, or at contact;
4. brake: from the first contact, a quintic brings the palm to rest in `brake_time` seconds after
   `brake_travel` x v T of travel; then it holds there.

Tracking closes the loop on the arm's measured motion: every step re-plans from where the palm is
and how fast it moves, so a slow or fast velocity servo (the joint-damping randomisation scales
kv by 0.75-1.5) changes the next command, not the outcome. The Cartesian command
[v_des + k_p (p_plan - p); k_r e_R] maps to joint velocities by damped least squares on the palm
site's Jacobian, with a null-space pull to the ready posture:
    qdot = J^T (J J^T + lambda^2 I)^-1 x + (I - J^+ J) k_n (q_ready - q).
The palm keeps its ready orientation (turning it to face the object measured worse).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from dydex.assets.robot import AGENT_SIDES, grip_targets
from dydex.demos.kinematics import rotation_error
from dydex.demos.trajectory import GRAVITY, eval_quintic, quintic
from dydex.envs.handover import ACTION_DIM, HandoverEnv
from dydex.envs.privileged import PrivilegedState

ARM_DOF = 7

READY, INTERCEPT, BRAKE = 0, 1, 2
"""Phases of the catch, per env."""


@dataclass(frozen=True)
class ScriptedCatcherConfig:
    """The privileged catcher's parameters (times in seconds, distances in metres)."""

    catch_height: float = 0.0
    """Height of the object's centre at the planned meeting, relative to p_target's z."""
    give: tuple[float, float, float] = (0.55, 0.55, 0.5)
    """Palm velocity at the meeting as a fraction of the object's, per world axis (x, y, z)."""
    landing: tuple[float, float] = (0.0, 0.0)
    """Metres, palm frame: where on the palm the object's centre is aimed, from the point it
    rests on in the grasp keyframe, (toward the thumb side, toward the fingertips)."""
    close_lead: float = 0.05
    """The fingers start to close this long before the predicted contact (or at contact)."""
    brake_time: float = 0.15
    """Seconds from first contact to rest."""
    brake_travel: float = 0.3
    """Palm travel while braking, as a fraction of v T (its speed at contact times brake_time)."""
    grip: tuple[float, float, float, float, float, float] | None = None
    """Hand joint targets after the grip closes, radians (thumb yaw, thumb pitch, index, middle,
    ring, little); None: the thrower's grasp targets (`assets.robot.grip_targets`)."""
    min_plan_time: float = 0.1
    """The intercept is never planned over less than this: the last steps before the meeting ask for
    a gentle approach, not a jump. Measured (docs/results.md), a catcher student distilled from the
    catcher with 0.1 caught 94.2 / 93.3 % of the experts' throws against 89.6 / 88.0 % with 0.02."""
    position_gain: float = 8.0
    """k_p, 1/s: pull of the commanded palm velocity toward the plan's position."""
    orientation_gain: float = 8.0
    """k_r, 1/s: pull of the palm's orientation toward its ready orientation."""
    nullspace_gain: float = 2.0
    """k_n, 1/s: pull of the redundant joint motion toward the ready posture."""
    damping: float = 0.02
    """lambda of the damped least-squares solve."""
    release_speed: float = 0.3
    """m/s: the object counts as thrown once it has left the thrower's hand (`release_steps`) and
    moves this fast toward the catcher's palm (horizontally)."""
    release_steps: int = 2
    """Control steps without thrower contact before the object counts as thrown (an object that
    hops on the palm during the swing loses contact for a step or two)."""
    release_clearance: float = 0.03
    """Metres: ... and its centre is this much farther from the thrower's palm than when held."""
    arrive_early: float = 0.07
    """Seconds: the intercept plans to reach the meeting point this long before the object does.
    Under the env's arm filter (`EnvConfig.action_filter`) the palm follows its commands late;
    arriving early makes up for it. Measured (docs/experts.md, seed 11): under the pair's (0.5,
    0.35) filter the experts caught 89.1 % on time and 97.5 % with 0.07 (0: on time)."""
    max_reach: float = 0.3
    """The palm's goal stays within this distance of its ready position (never chase the object
    into the thrower's hand)."""

    def __post_init__(self) -> None:
        for name in (
            "close_lead",
            "brake_travel",
            "position_gain",
            "orientation_gain",
            "nullspace_gain",
            "arrive_early",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"ScriptedCatcherConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.release_steps < 1:
            raise ValueError(f"ScriptedCatcherConfig.release_steps must be >= 1, got {self.release_steps}")
        for name in ("brake_time", "min_plan_time", "damping", "release_speed", "max_reach"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ScriptedCatcherConfig.{name} must be > 0, got {getattr(self, name)}")
        if len(self.landing) != 2:
            raise ValueError(f"ScriptedCatcherConfig.landing must be 2 offsets (m), got {self.landing}")
        if self.grip is not None and len(self.grip) != 6:
            raise ValueError(
                "ScriptedCatcherConfig.grip must be 6 joint targets (thumb yaw, thumb pitch, index, "
                f"middle, ring, little; radians), got {self.grip}"
            )
        if len(self.give) != 3 or not all(0.0 <= g <= 1.5 for g in self.give):
            raise ValueError(f"ScriptedCatcherConfig.give must be 3 fractions in [0, 1.5], got {self.give}")


def crossing(
    p: np.ndarray, v: np.ndarray, z: np.ndarray, g: float = GRAVITY
) -> tuple[np.ndarray, np.ndarray]:
    """When and where a free point launched from `p` with `v` crosses height `z` on the way down.

    Solves z = p_z + v_z t - g t^2 / 2 for its later root. Where the point never reaches `z`
    (its apex is below `z`), t is NaN.
    Shapes: p, v (n, 3); z (n,) -> t (n,) seconds, point (n, 3) metres.
    """
    disc = v[:, 2] ** 2 + 2.0 * g * (p[:, 2] - z)
    ok = disc >= 0.0
    t = np.where(ok, (v[:, 2] + np.sqrt(np.where(ok, disc, 0.0))) / g, np.nan)
    point = p + v * t[:, None]
    point[:, 2] = z
    return t, point


class ScriptedCatcher:
    """The privileged catcher for every env of a `HandoverEnv` (the `catcher` agent).

    Call `act(state)` once before every `env.step` with `PrivilegedState.from_env(env)`.

    Args:
        env: the batched env (its model gives the kinematics, its objects the palm offsets).
        cfg: the catcher's parameters.
    """

    def __init__(self, env: HandoverEnv, cfg: ScriptedCatcherConfig | None = None) -> None:
        self.cfg = cfg or ScriptedCatcherConfig()
        self.dt = env.step_dt
        model = env.scene.model
        self.model = model
        self.data = mujoco.MjData(model)
        side = env.scene.robot.agent("catcher")
        joints = [model.joint(j).id for j in side.arm_joints]
        self._qpos = model.jnt_qposadr[joints]
        self._dof = model.jnt_dofadr[joints]
        self._site = model.site(side.palm_site).id
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        idx = env.indices["catcher"]
        self.vmax = idx.ctrl_hi[idx.arm]
        lo, hi = idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]
        self.open_hand = env.hold_action()["catcher"][0, ARM_DOF:]
        targets = grip_targets(AGENT_SIDES["catcher"])
        grip = (
            np.array([targets[a] for a in side.hand_actuators])
            if self.cfg.grip is None
            else np.array(self.cfg.grip)
        )
        self.closed_hand = np.clip(2.0 * (grip - lo) / (hi - lo) - 1.0, -1.0, 1.0)
        n = env.num_envs
        # The object's centre over the palm site when it rests there, palm frame (per env's object).
        self.offset = np.zeros((n, 3))
        for k, g in enumerate(env.groups):
            self.offset[g.env_ids] = env.palm_grasp[k][0]
        # Palm frame: x the normal, y across the palm (the thumb's side), z toward the wrist.
        self.aim = self.offset + np.array([0.0, self.cfg.landing[0], -self.cfg.landing[1]])
        self.phase = np.zeros(n, dtype=np.int64)
        self.free_steps = np.zeros(n, dtype=np.int64)
        self.closing = np.zeros(n, dtype=bool)
        self.q_ready = np.zeros((n, ARM_DOF))
        self.p_ready = np.zeros((n, 3))
        self.R_ready = np.tile(np.eye(3), (n, 1, 1))
        self.acc = np.zeros((n, 3))
        """The current plan's acceleration at the start of the coming step, m/s^2."""
        self.brake_plan = np.zeros((6, n, 3))
        self.brake_start = np.zeros(n, dtype=np.int64)
        self.predicted = np.full((n, 3), np.nan)
        """The last predicted meeting point of the object's centre, world, metres (NaN: none yet)."""

    # ------------------------------------------------------------------ kinematics

    def kinematics(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Palm-site pose and Jacobian at arm angles `q_arm`.

        Shapes: (n, 7) -> position (n, 3), rotation (n, 3, 3), Jacobian [linear; angular] (n, 6, 7).
        """
        n = len(q_arm)
        pos, rot, jac = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 6, ARM_DOF))
        m, d = self.model, self.data
        for i in range(n):
            d.qpos[self._qpos] = q_arm[i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self._site)
            pos[i] = d.site_xpos[self._site]
            rot[i] = d.site_xmat[self._site].reshape(3, 3)
            jac[i, :3] = self._jacp[:, self._dof]
            jac[i, 3:] = self._jacr[:, self._dof]
        return pos, rot, jac

    def in_phase(self, episode_step: np.ndarray, phase: str, window: float = 0.0) -> np.ndarray:
        """Per env, whether the catch is in `phase`: "intercept" (from the throw to the first
        contact), "brake" (the first `window` seconds after the first contact) or "hold" (after
        them). `episode_step`: the steps of the state the last `act` read. Shape: (num_envs,)."""
        if phase == "intercept":
            return self.phase == INTERCEPT
        if phase not in ("brake", "hold"):
            raise ValueError(f"phase must be 'intercept', 'brake' or 'hold', got {phase!r}")
        braking = episode_step - self.brake_start < round(window / self.dt)
        return (self.phase == BRAKE) & (braking if phase == "brake" else ~braking)

    # ------------------------------------------------------------------ acting

    def act(self, state: PrivilegedState) -> np.ndarray:
        """The catcher's normalised action for the coming control step. Shape: (num_envs, 13)."""
        cfg, dt = self.cfg, self.dt
        q = state.q["catcher"][:, :ARM_DOF]
        qdot = state.qdot["catcher"][:, :ARM_DOF]
        pos, rot, jac = self.kinematics(q)
        vel = np.einsum("nij,nj->ni", jac[:, :3], qdot)

        fresh = state.episode_step == 0
        if fresh.any():
            self.phase[fresh] = READY
            self.closing[fresh] = False
            self.q_ready[fresh], self.p_ready[fresh], self.R_ready[fresh] = q[fresh], pos[fresh], rot[fresh]
            self.acc[fresh] = 0.0
            self.predicted[fresh] = np.nan

        self.free_steps = np.where(state.contact["thrower"] | fresh, 0, self.free_steps + 1)
        toward = self.p_ready - state.p_obj
        toward[:, 2] = 0.0
        toward /= np.maximum(np.linalg.norm(toward, axis=1, keepdims=True), 1e-6)
        approach = np.einsum("ni,ni->n", toward, state.v_obj)
        away = np.linalg.norm(state.p_obj - state.palm_pos["thrower"], axis=1)
        away -= np.linalg.norm(self.offset, axis=1) + cfg.release_clearance
        thrown = (self.free_steps >= cfg.release_steps) & (approach > cfg.release_speed) & (away > 0)
        self.phase[(self.phase == READY) & thrown] = INTERCEPT
        touched = state.contact["catcher"] & (self.phase == INTERCEPT)
        if touched.any():
            self._start_brake(np.flatnonzero(touched), pos, vel, state.episode_step)

        p_des, v_des = self.p_ready.copy(), np.zeros((len(q), 3))
        catching = self.phase == INTERCEPT
        if catching.any():
            p_des[catching], v_des[catching] = self._intercept(catching, state, pos, vel, rot)
        braking = self.phase == BRAKE
        if braking.any():
            t = (state.episode_step[braking] - self.brake_start[braking] + 1) * dt
            t = np.minimum(t, cfg.brake_time)
            p_b, v_b, _ = eval_quintic(self.brake_plan[:, braking], t)
            p_des[braking], v_des[braking] = p_b, v_b
        self.closing |= state.contact["catcher"] & (self.phase != READY)

        # Cartesian command -> joint velocities (damped least squares + null space).
        x = np.concatenate(
            [
                v_des + cfg.position_gain * (p_des - pos),
                cfg.orientation_gain * _rotation_errors(self.R_ready, rot),
            ],
            axis=1,
        )
        JJt = jac @ jac.transpose(0, 2, 1) + cfg.damping**2 * np.eye(6)
        qdot_cmd = np.einsum("nji,nj->ni", jac, np.linalg.solve(JJt, x[..., None])[..., 0])
        J_pinv = jac.transpose(0, 2, 1) @ np.linalg.inv(JJt)
        null = np.eye(ARM_DOF) - J_pinv @ jac
        qdot_cmd += np.einsum("nij,nj->ni", null, cfg.nullspace_gain * (self.q_ready - q))

        action = np.empty((len(q), ACTION_DIM))
        action[:, :ARM_DOF] = np.clip(qdot_cmd / self.vmax, -1.0, 1.0)
        action[:, ARM_DOF:] = np.where(self.closing[:, None], self.closed_hand, self.open_hand)
        return action

    def _intercept(self, rows, state, pos, vel, rot) -> tuple[np.ndarray, np.ndarray]:
        """Re-plan the palm's path toward the predicted meeting for the rows in the boolean mask
        `rows`; returns the desired palm position (where it is) and velocity (the plan's mean over
        the coming step). Shapes: (m, 3) each."""
        cfg, dt = self.cfg, self.dt
        p_obj, v_obj = state.p_obj[rows], state.v_obj[rows]
        z = state.target[rows, 2] + cfg.catch_height
        t, meet = crossing(p_obj, v_obj, z)
        # Never reaching the catch height on this arc (still being thrown, or already past it): keep
        # the ready pose, or the hold after a bounce.
        unreachable = np.isnan(t)
        t = np.where(unreachable, 1.0, t)
        meet[unreachable] = (self.p_ready[rows] + np.einsum("nij,nj->ni", rot[rows], self.offset[rows]))[
            unreachable
        ]
        self.predicted[rows] = meet
        v_meet = v_obj + np.array([0.0, 0.0, -GRAVITY]) * t[:, None]
        offset_world = np.einsum("nij,nj->ni", rot[rows], self.aim[rows])
        palm_goal = meet - offset_world
        reach = palm_goal - self.p_ready[rows]
        far = np.linalg.norm(reach, axis=1, keepdims=True)
        palm_goal = self.p_ready[rows] + reach * np.minimum(1.0, cfg.max_reach / np.maximum(far, 1e-9))
        palm_vel = v_meet * np.asarray(cfg.give)
        palm_vel[unreachable] = 0.0  # back to the ready pose at rest
        T = np.maximum(t - cfg.arrive_early, cfg.min_plan_time)
        coeffs = quintic(
            pos[rows], vel[rows], self.acc[rows], palm_goal, palm_vel, np.zeros_like(palm_vel), T
        )
        step = np.minimum(dt, T)
        p_next, _, a_next = eval_quintic(coeffs, step)
        self.acc[rows] = a_next
        self.closing[np.flatnonzero(rows)[t < cfg.close_lead]] = True
        # Re-planned from where the palm is: no position error to correct, and the command is the
        # mean velocity that covers the plan's coming step.
        return pos[rows], (p_next - pos[rows]) / step[:, None]

    def _start_brake(self, ids: np.ndarray, pos, vel, step) -> None:
        cfg = self.cfg
        v0 = vel[ids]
        goal = pos[ids] + cfg.brake_travel * v0 * cfg.brake_time
        zeros = np.zeros_like(v0)
        self.brake_plan[:, ids] = quintic(pos[ids], v0, zeros, goal, zeros, zeros, cfg.brake_time)
        self.brake_start[ids] = step[ids]
        self.p_ready[ids] = goal  # where the palm holds after the brake
        self.phase[ids] = BRAKE


def _rotation_errors(R_des: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Per env, the rotation vector (world) turning R onto R_des. Shapes: (n, 3, 3) -> (n, 3)."""
    return np.stack([rotation_error(a, b) for a, b in zip(R_des, R, strict=True)])
