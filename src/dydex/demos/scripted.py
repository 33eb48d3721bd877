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
from dydex.demos.thrower_config import ARM_DOF, HAND_DOF, ScriptedThrowerConfig
from dydex.demos.trajectory import (
    PEAK_VELOCITY_FACTOR,
    ballistic_velocity,
    eval_quintic,
    minimum_jerk,
    quintic,
)
from dydex.envs.handover import HandoverEnv

__all__ = ["ARM_DOF", "HAND_DOF", "ScriptedThrower", "ScriptedThrowerConfig", "ThrowSample"]

UP = np.array([0.0, 0.0, 1.0])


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
        self.progress = np.zeros(n, dtype=np.int64)
        """The plan step being followed when `track` is "progress"."""
        self.step_index = np.zeros(n, dtype=np.int64)
        """The plan step each env's last action was taken from (its time step, or `progress`)."""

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
        self.progress[env_ids] = -1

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
        if cfg.windup_start_speed > 0:
            v0 = cfg.windup_start_speed * (q_b - q0) / throw.windup
            plan[w] = eval_quintic(quintic(q0, v0, zero, q_b, zero, zero, throw.windup), t[w] - t_windup0)[0]
        else:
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

    def _advance(self, q: np.ndarray) -> np.ndarray:
        """`progress` one step on where `q` is within `track_tolerance` of it, else the nearest of
        the next 4 plan steps to `q` (ties: the later). Shape: (n, 7) -> (n,)."""
        rows, last = np.arange(len(q)), self.q_plan.shape[1] - 2
        steps = np.clip(self.progress[:, None] + np.arange(4), 0, last)
        dist = np.linalg.norm(self.q_plan[rows[:, None], steps] - q[:, None], axis=2)
        nearest = steps[rows, 3 - np.argmin(dist[:, ::-1] - 1e-9 * np.arange(4)[::-1], axis=1)]
        on_time = np.minimum(self.progress + 1, last)
        close = np.linalg.norm(self.q_plan[rows, on_time] - q, axis=1) <= self.cfg.track_tolerance
        self.progress = np.where(close, on_time, np.maximum(nearest, self.progress))
        return np.minimum(self.progress + self.cfg.track_lead, last)

    def act(self) -> np.ndarray:
        """The thrower's normalised action to execute in the coming control step (disturbed when
        `action_noise` > 0; the clean one is left in `label`). Shape: (num_envs, 13)."""
        env = self.env
        fresh = np.flatnonzero((env.episode_length == 0) | ~self.planned)
        if fresh.size:
            self.plan(fresh)
        if self.cfg.observed_q:
            q = env.layout.obs["thrower"].read(env.last_obs["thrower"], "q")[:, :ARM_DOF]
        else:
            q = env.gather("qpos")[:, self.arm_qpos]
        k = env.episode_length if self.cfg.track == "time" else self._advance(q)
        self.step_index = k
        if self.cfg.aim_at_release:
            for g, kin in zip(env.groups, self._kin, strict=True):
                for i in np.flatnonzero(k[g.env_ids] == self.release_step[g.env_ids] - 1):
                    self.aim_release(int(g.env_ids[i]), kin, g.sim.qpos[i].copy())
        rows = np.arange(env.num_envs)
        self.label = self.command(rows, k, q)
        return self.perturb(rows, k, self.label)
