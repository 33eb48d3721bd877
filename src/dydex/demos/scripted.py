"""A scripted human-like thrower: the default source of demonstrations (paper §III-B).

The paper teleoperates the right arm to toss the object to the left hand. No person is at every
user's machine, so dydex ships a scripted thrower that moves the way a person tosses underhand.
Per throw, with p the point of the hand where the object's centre sits, every phase in joint space:

1. reaction: the arm rests in the grasp pose q_0 for a random delay;
2. wind-up: a rest-to-rest minimum-jerk back-swing q_0 -> q_b,
       q(tau) = q_0 + (q_b - q_0)(10 tau^3 - 15 tau^4 + 6 tau^5);
3. swing: the first half of a rest-to-rest minimum-jerk motion from q_b to q_b + 2 (q_s - q_b),
   which reaches qdot_r with zero acceleration at q_s (peak speed 1.875 D / T: q_s - q_b =
   qdot_r T_swing / 1.875), released near its peak speed as humans do;
4. plateau: `release_plateau` control steps at the constant joint velocity qdot_r, q_s -> q_r. A
   velocity-servoed arm changes speed in a burst at every control step; the bursts of the swing
   make the object hop on the palm, and on the plateau it settles before it is let go;
5. release: the fingers open (`release_lead` steps early); on the last step the launch is re-solved
   from where the object really sits in the hand;
6. follow-through: a quintic brakes the arm from qdot_r to rest with an initial deceleration well
   above g, so the palm drops away from the object.

Release, from ballistics. p_r is the back-swing point moved along the launch: p_r = p_b + v_b
(T_swing / 1.875 + T_plateau), and v_b carries a free object from p_r through the aim point in the
flight time T_f under MuJoCo's discrete integrator (`trajectory.ballistic_velocity`); the two are
solved together (a fixed point). The release pose q_r places p at p_r with the palm level (IK), and
qdot_r solves J(q_r) qdot_r = [v_b; 0] with the least weighted effort (the hand does not turn).

Rehearsal (`rehearsals` > 0). A release from a soft, moving palm is not a point launch: the object
slides, and the fingers brush it as they open, so a purely ballistic aim misses by a few
centimetres. As a person's internal forward model does, the thrower rehearses each throw in a
private copy of its env's simulation, measures where the rehearsed flight passes the target, and
moves its aim point by Broyden's method (a secant update of d(miss)/d(aim)) before it throws. The
motion stays the same minimum-jerk movement; only the aim point moves (by a few centimetres).

Human-like variability (seeded): each throw samples its reaction delay, wind-up, swing and flight
times and the depth of the dip; the ballistic solve compensates each, so throws differ in timing
and arc but all aim at p_target.

Tracking. The arm is velocity-servoed at 60 Hz; the command closes the loop on joint positions,
    qdot_cmd(t_k) = (q_p(t_k + dt) - q_p(t_k)) / dt + k_p (q_p(t_k) - q(t_k)),
the plan's mean velocity over the coming step plus a proportional correction, except on the
plateau, where it is qdot_r alone (a correction there is a velocity burst).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dydex.demos.kinematics import HandPointKinematics, axis_angle_matrix
from dydex.demos.rehearsal import Rehearsal
from dydex.demos.trajectory import (
    PEAK_VELOCITY_FACTOR,
    ballistic_velocity,
    eval_quintic,
    minimum_jerk,
    quintic,
)
from dydex.envs.handover import HandoverEnv

ARM_DOF = 7
HAND_DOF = 6
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ScriptedThrowerConfig:
    """The scripted human-like thrower. (low, high) ranges are sampled uniformly, per throw."""

    reaction_delay: tuple[float, float] = (0.10, 0.30)
    """Seconds the arm rests in the grasp pose before the wind-up starts."""
    windup_duration: tuple[float, float] = (0.45, 0.65)
    """Seconds of the minimum-jerk back-swing."""
    swing_duration: tuple[float, float] = (0.24, 0.30)
    """Seconds of the forward swing, from rest at the bottom of the back-swing to the plateau. A
    slower swing accelerates the object less hard, so a long one (sugar box, bottle) leaves the
    palm without tumbling: with the privileged catcher, (0.18, 0.24) s gave 92 % success on the
    unseen objects, (0.24, 0.30) s 95 % (docs/experts.md)."""
    flight_time: tuple[float, float] = (0.30, 0.36)
    """Seconds from release to the object's centre passing p_target (apex 7-16 cm above the
    release). Longer, higher arcs need a faster swing that the palm holds the object through
    less well (docs/demos.md: 0.38-0.45 s gave 86 % within 5 cm, 0.42-0.50 s 47 %)."""
    windup_offset: tuple[float, float, float] = (0.0, 0.0, -0.08)
    """Back-swing: displacement of the hand from the grasp pose, world frame, metres (a dip)."""
    amplitude: tuple[float, float] = (0.75, 1.25)
    """Scale of `windup_offset` per throw (trial-to-trial variability of the movement's extent)."""
    release_plateau: int = 2
    """Control steps at the constant release joint velocity before the release."""
    release_lead: int = 1
    """Control steps before the release at which the fingers start to open."""
    followthrough_duration: float = 0.30
    """Seconds of the follow-through, from release to rest."""
    followthrough_travel: float = 0.08
    """The follow-through ends at q_r + qdot_r * followthrough_duration * this (joint space): how far
    the hand carries on after the release (0.08: ~4 cm at 1.5 m/s). A person tossing to their own
    other hand stops the tossing hand short, out of the catching hand's way; 1/3 carried the palm
    ~15 cm on toward the catcher, to 0.22-0.25 m from its palm at the catch, and cost the
    privileged pair 14 points on the unseen objects (docs/experts.md)."""
    brake_time: float = 0.02
    """The follow-through's initial deceleration is qdot_r / brake_time (0.02 s: ~8 g at 1.5 m/s)."""
    joint_cost: tuple[float, float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0)
    """Weights W of the release joint-velocity solve, shoulder to wrist: the wrist does less."""
    position_gain: float = 20.0
    """k_p, 1/s: correction of the commanded joint velocity by the joint-position tracking error."""
    open_hand: tuple[float, float, float, float, float, float] = (0.9, 0.0, 0.0, 0.0, 0.0, 0.0)
    """Hand joint targets after release, radians (thumb yaw, thumb pitch, index, middle, ring,
    little): fingers extended, the thumb kept where it is so that it does not sweep the object."""
    aim_at_release: bool = True
    """Re-solve the launch velocity on the last step from where the object really sits in the hand."""
    action_noise: float = 0.0
    """Std of Gaussian noise added to the executed arm action (normalised units) before the
    plateau, while `label` keeps the clean action: demonstrations in the style of DART (Laskey et
    al. 2017) that also show how the thrower recovers from a disturbance, for behaviour cloning.
    The noise is drawn per throw in advance, so rehearsals see the same disturbance."""
    rehearsals: int = 6
    """Most rehearsed throws per real throw: the first measures the plain ballistic aim's miss,
    each further one tries a corrected aim point (0 or 1: the plain ballistic aim is thrown)."""
    aim_tolerance: float = 0.01
    """Metres: stop rehearsing once a rehearsed flight passes this close to p_target."""

    def __post_init__(self) -> None:
        for name in ("reaction_delay", "windup_duration", "swing_duration", "flight_time", "amplitude"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(
                    f"ScriptedThrowerConfig.{name} must satisfy 0 <= low <= high, got {(lo, hi)}"
                )
        for name in ("windup_duration", "swing_duration", "flight_time"):
            if getattr(self, name)[0] <= 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be > 0 s, got {getattr(self, name)}")
        if not 0.0 <= self.followthrough_travel <= 1.0:
            raise ValueError(
                "ScriptedThrowerConfig.followthrough_travel must be in [0, 1], "
                f"got {self.followthrough_travel}"
            )
        for name in ("followthrough_duration", "brake_time"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be > 0 s, got {getattr(self, name)}")
        if not self.aim_tolerance >= 0:
            raise ValueError(f"ScriptedThrowerConfig.aim_tolerance must be >= 0 m, got {self.aim_tolerance}")
        if self.position_gain < 0:
            raise ValueError(
                f"ScriptedThrowerConfig.position_gain must be >= 0 1/s, got {self.position_gain}"
            )
        for name, size in (("windup_offset", 3), ("joint_cost", ARM_DOF), ("open_hand", HAND_DOF)):
            if len(getattr(self, name)) != size:
                raise ValueError(
                    f"ScriptedThrowerConfig.{name} must have {size} entries, got {getattr(self, name)}"
                )
        if min(self.joint_cost) <= 0:
            raise ValueError(f"ScriptedThrowerConfig.joint_cost must be > 0, got {self.joint_cost}")
        if not self.action_noise >= 0:
            raise ValueError(f"ScriptedThrowerConfig.action_noise must be >= 0, got {self.action_noise}")
        for name in ("release_plateau", "release_lead", "rehearsals"):
            if getattr(self, name) < 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass
class ThrowSample:
    """The sampled variability of one throw."""

    delay: float
    """Reaction delay, seconds."""
    windup: float
    """Wind-up duration, seconds."""
    swing: float
    """Swing duration, seconds."""
    flight: float
    """Flight time, seconds."""
    amplitude: float
    """Scale of the dip (`windup_offset`)."""


class ScriptedThrower:
    """Plans and tracks one human-like throw per episode for every env of a `HandoverEnv`.

    Call `act()` once before every `env.step`: it plans a throw for each env whose episode just
    started (episode_length 0) and returns the thrower's normalised action. The catcher is not
    driven: pair it with `env.hold_action()["catcher"]`.

    Args:
        env: the batched env.
        cfg: the thrower's parameters.
        seed: seed of the variability generator.
    """

    def __init__(self, env: HandoverEnv, cfg: ScriptedThrowerConfig | None = None, seed: int = 0) -> None:
        self.env = env
        self.cfg = cfg or ScriptedThrowerConfig()
        self.rng = np.random.default_rng(seed)
        n = env.num_envs
        idx = env.indices["thrower"]
        self.arm_qpos = idx.qpos[:ARM_DOF]
        self.vmax = idx.ctrl_hi[idx.arm]
        lo, hi = idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]
        self.open_action = np.clip(2.0 * (np.asarray(self.cfg.open_hand) - lo) / (hi - lo) - 1.0, -1.0, 1.0)
        self.hold_action = env.hold_action()["thrower"][0]
        model = env.scene.model
        hand_body = int(model.site_bodyid[idx.palm_site])
        joints = env.scene.robot.agent("thrower").arm_joints
        joint_range = np.array([model.jnt_range[model.joint(j).id] for j in joints])
        self._kin = [
            HandPointKinematics(g.sim.model, hand_body, self.arm_qpos, idx.qvel[:ARM_DOF], joint_range)
            for g in env.groups
        ]
        self._rehearsal = [Rehearsal(env, g) for g in env.groups]
        self.obj_body = env.object_indices.body
        self.dt = env.step_dt
        self.q_plan = np.zeros((n, env.max_episode_length + 2, ARM_DOF))
        """Planned arm joint angles at each control step of the episode, radians. Shape: (n, T + 2, 7)."""
        self.release_step = np.zeros(n, dtype=np.int64)
        """Control step at whose start the object is let go (the hand starts braking)."""
        self.plateau_step = np.zeros(n, dtype=np.int64)
        """Control step at which the constant-velocity plateau starts."""
        self.release_pos = np.zeros((n, 3))
        """Launch point p_r, world frame, metres (updated at release when `aim_at_release`)."""
        self.release_vel = np.zeros((n, 3))
        """Launch velocity v_b, world frame, m/s (updated at release when `aim_at_release`)."""
        self.release_qvel = np.zeros((n, ARM_DOF))
        """Release joint velocities, rad/s."""
        self.flight_time = np.zeros(n)
        """Planned flight time, seconds."""
        self.aim = np.zeros((n, 3))
        """The aim point the ballistic solve uses (p_target, moved by the rehearsals), world, metres."""
        self.rehearsed_miss = np.full(n, np.nan)
        """Distance (m) by which the chosen rehearsal passed p_target (NaN without rehearsals)."""
        self.rehearsal_count = np.zeros(n, dtype=np.int64)
        """Rehearsals the current throw took."""
        self.noise = np.zeros((n, env.max_episode_length + 2, ARM_DOF))
        """Disturbance added to the executed arm action (`action_noise`). Shape: (n, T + 2, 7)."""
        self.label = np.zeros((n, 13))
        """The clean action of the last `act()` (what demonstrations record). Shape: (n, 13)."""
        self.planned = np.zeros(n, dtype=bool)

    # ------------------------------------------------------------------ planning

    def plan(self, env_ids: np.ndarray) -> None:
        """Plan a throw from the current state of the given envs (at the start of their episodes)."""
        env_ids = np.asarray(env_ids, dtype=np.int64)
        for g, kin, rehearsal in zip(self.env.groups, self._kin, self._rehearsal, strict=True):
            for i in np.flatnonzero(np.isin(g.env_ids, env_ids)):
                e = int(g.env_ids[i])
                qpos = g.sim.qpos[i].copy()
                throw = self._sample()
                if self.cfg.action_noise > 0:
                    self.noise[e] = self.rng.normal(0.0, self.cfg.action_noise, self.noise[e].shape)
                target = self.env.target[e].copy()
                self._plan_one(e, kin, qpos, throw, target)
                if self.cfg.rehearsals:
                    self._refine_aim(e, i, kin, rehearsal, qpos, throw, target)
        self.planned[env_ids] = True

    def _sample(self) -> ThrowSample:
        cfg, rng = self.cfg, self.rng
        names = ("reaction_delay", "windup_duration", "swing_duration", "flight_time", "amplitude")
        return ThrowSample(*(float(rng.uniform(*getattr(cfg, name))) for name in names))

    def _refine_aim(self, e, i, kin, rehearsal, qpos, throw, target) -> None:
        """Rehearse the throw and move the aim point until a rehearsed flight passes the target
        within `aim_tolerance` (or `rehearsals` are spent); keep the best aim."""
        aim, B = target.copy(), np.eye(3)  # B ~ d(miss)/d(aim), Broyden-updated
        best_dist, best_aim = np.inf, aim.copy()
        prev = None
        count = 0
        for count in range(1, self.cfg.rehearsals + 1):
            miss = rehearsal.run(self, e, i, kin) - target
            dist = float(np.linalg.norm(miss))
            if dist < best_dist:
                best_dist, best_aim = dist, aim.copy()
            if dist < self.cfg.aim_tolerance or count == self.cfg.rehearsals:
                break
            if prev is not None:
                # Broyden: B <- B + (dm - B da) da^T / |da|^2
                da, dm = aim - prev[0], miss - prev[1]
                if da @ da > 1e-12:
                    B += np.outer(dm - B @ da, da) / (da @ da)
            prev = (aim.copy(), miss)
            try:
                step = np.linalg.solve(B, miss)
            except np.linalg.LinAlgError:
                step = miss
            aim = aim - np.clip(step, -0.1, 0.1)
            self._plan_one(e, kin, qpos, throw, aim)
        if not np.array_equal(best_aim, aim):
            self._plan_one(e, kin, qpos, throw, best_aim)
        self.rehearsed_miss[e] = best_dist
        self.rehearsal_count[e] = count

    def _plan_one(
        self, e: int, kin: HandPointKinematics, qpos: np.ndarray, throw: ThrowSample, aim: np.ndarray
    ) -> None:
        """Write env `e`'s joint plan for one throw at `aim` from configuration `qpos`."""
        cfg, dt = self.cfg, self.dt
        h = kin.model.opt.timestep
        t_plateau = cfg.release_plateau * dt
        # Release on a control-step boundary: the arm's velocity is constant within a control step.
        t_release = np.ceil((throw.delay + throw.windup + throw.swing + t_plateau) / dt - 1e-9) * dt
        t_windup0 = t_release - throw.windup - throw.swing - t_plateau
        t_bottom = t_windup0 + throw.windup
        t_swing, flight = throw.swing, throw.flight

        kin.set_state(qpos)
        hand_pos, R0 = kin.hand_frame()
        r_hand = R0.T @ (kin.data.xpos[self.obj_body] - hand_pos)  # the object's centre, hand frame
        q0 = qpos[self.arm_qpos].copy()
        p_b = hand_pos + R0 @ r_hand + throw.amplitude * np.asarray(cfg.windup_offset)
        # p_r = p_b + v_b (T_swing / 1.875 + T_plateau) and v_b(p_r): a contraction (v_b depends
        # on p_r only through the throw's length).
        lead = t_swing / PEAK_VELOCITY_FACTOR + t_plateau
        v_b = ballistic_velocity(p_b, aim, flight, dt=h)
        for _ in range(30):
            p_r = p_b + v_b * lead
            v_b = ballistic_velocity(p_r, aim, flight, dt=h)
        # The palm level at release: the smallest rotation of the grasp orientation doing it.
        axis = np.cross(R0[:, 0], UP)
        angle = np.arctan2(np.linalg.norm(axis), R0[:, 0] @ UP)
        R_r = axis_angle_matrix(axis / max(np.linalg.norm(axis), 1e-12), angle) @ R0
        q_r, _ = kin.ik(p_r, R_r, r_hand, q0)
        qdot_r = kin.rates(q_r, r_hand, v_b, np.zeros(3), np.asarray(cfg.joint_cost))
        q_s = q_r - qdot_r * t_plateau
        q_b = np.clip(q_s - qdot_r * t_swing / PEAK_VELOCITY_FACTOR, kin.lo, kin.hi)
        t_ft = cfg.followthrough_duration
        q_f = np.clip(q_r + qdot_r * t_ft * cfg.followthrough_travel, kin.lo, kin.hi)
        zero = np.zeros(ARM_DOF)
        # (q_b, 0, 0) -> (q_s, qdot_r, 0): the first half of a rest-to-rest minimum-jerk motion
        # (exactly so unless q_b was clipped to a joint limit).
        swing = quintic(q_b, zero, zero, q_s, qdot_r, zero, t_swing)
        followthrough = quintic(q_r, qdot_r, -qdot_r / cfg.brake_time, q_f, zero, zero, t_ft)

        t = np.arange(self.q_plan.shape[1]) * dt
        bounds = [t_windup0, t_bottom, t_bottom + t_swing, t_release, t_release + t_ft]
        phase = np.searchsorted(bounds, t + 1e-9, side="right")
        plan = np.empty((t.size, ARM_DOF))
        plan[phase == 0] = q0
        w = phase == 1
        plan[w] = minimum_jerk(q0, q_b, throw.windup, t[w] - t_windup0)[0]
        w = phase == 2
        plan[w] = eval_quintic(swing, t[w] - t_bottom)[0]
        w = phase == 3
        plan[w] = q_s + qdot_r * (t[w, None] - bounds[2])
        w = phase == 4
        plan[w] = eval_quintic(followthrough, t[w] - t_release)[0]
        plan[phase >= 5] = q_f
        self.q_plan[e] = plan
        self.release_step[e] = int(round(t_release / dt))
        self.plateau_step[e] = int(round(bounds[2] / dt))
        self.release_pos[e], self.release_vel[e], self.release_qvel[e] = p_r, v_b, qdot_r
        self.flight_time[e] = flight
        self.aim[e] = aim

    def aim_release(self, e: int, kin: HandPointKinematics, qpos: np.ndarray) -> None:
        """Re-solve env `e`'s release joint velocity from the object's measured place in the hand.

        Called on the last step before release with the env's full configuration `qpos`: the
        launch point is where the object will be at the end of this step, the hand still unturned.
        """
        kin.set_state(qpos)
        hand_pos, R = kin.hand_frame()
        r_hand = R.T @ (kin.data.xpos[self.obj_body] - hand_pos)
        q = qpos[self.arm_qpos]
        qdot = self.release_qvel[e]
        cost = np.asarray(self.cfg.joint_cost)
        h = kin.model.opt.timestep
        for _ in range(3):
            q_end = q + qdot * self.dt
            p_r, _ = kin.pose(q_end, r_hand)
            v_b = ballistic_velocity(p_r, self.aim[e], self.flight_time[e], dt=h)
            qdot = kin.rates(q_end, r_hand, v_b, np.zeros(3), cost)
        self.release_qvel[e], self.release_vel[e], self.release_pos[e] = qdot, v_b, p_r

    # ------------------------------------------------------------------ tracking

    def command(self, rows: np.ndarray, k: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Normalised thrower actions of envs `rows` at control steps `k` with arm angles `q`.

        Shapes: rows (m,), k (m,), q (m, 7) radians -> (m, 13). `release_qvel` must already be
        re-aimed for rows on their last step before release.
        """
        k = np.minimum(k, self.q_plan.shape[1] - 2)
        now, nxt = self.q_plan[rows, k], self.q_plan[rows, k + 1]
        plateau = (k >= self.plateau_step[rows]) & (k < self.release_step[rows])
        gain = np.where(plateau, 0.0, self.cfg.position_gain)
        qdot = (nxt - now) / self.dt + gain[:, None] * (now - q)
        last = k == self.release_step[rows] - 1
        qdot[last] = self.release_qvel[rows[last]]
        action = np.tile(self.hold_action, (len(rows), 1))
        action[:, :ARM_DOF] = np.clip(qdot / self.vmax, -1.0, 1.0)
        action[k >= self.release_step[rows] - self.cfg.release_lead, ARM_DOF:] = self.open_action
        return action

    def perturb(self, rows: np.ndarray, k: np.ndarray, action: np.ndarray) -> np.ndarray:
        """`action` with the rows' disturbance added to the arm before the plateau (`action_noise`)."""
        if self.cfg.action_noise == 0:
            return action
        k = np.minimum(k, self.noise.shape[1] - 1)
        noisy = action.copy()
        on = (k < self.plateau_step[rows])[:, None]
        noisy[:, :ARM_DOF] = np.clip(action[:, :ARM_DOF] + on * self.noise[rows, k], -1.0, 1.0)
        return noisy

    def act(self) -> np.ndarray:
        """The thrower's normalised action to execute in the coming control step (disturbed when
        `action_noise` > 0; the clean one is left in `label`). Shape: (num_envs, 13)."""
        env = self.env
        fresh = np.flatnonzero((env.episode_length == 0) | ~self.planned)
        if fresh.size:
            self.plan(fresh)
        k = env.episode_length
        if self.cfg.aim_at_release:
            for g, kin in zip(env.groups, self._kin, strict=True):
                for i in np.flatnonzero(k[g.env_ids] == self.release_step[g.env_ids] - 1):
                    self.aim_release(int(g.env_ids[i]), kin, g.sim.qpos[i].copy())
        q = env.gather("qpos")[:, self.arm_qpos]
        rows = np.arange(env.num_envs)
        self.label = self.command(rows, k, q)
        return self.perturb(rows, k, self.label)
