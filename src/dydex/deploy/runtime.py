"""The deployment runtime: one object per robot, one `step` per control period, ONNX through onnxruntime.

    runtime = Runtime("out/export/mappo_rgb")
    runtime.reset()                                   # a new episode: history and filter cleared
    cmd = runtime.step(frame, q, qdot, p_target, t)   # every 1 / control.rate_hz seconds
    cmd.arm_velocity["thrower"], cmd.hand_position["catcher"], cmd.interventions

Per step: the frame (an RGB image (H, W, 3) uint8 for an RGB export, else the 8-vector f from an
external tracker; None when none came) goes through the encoder; f_t is pushed onto the feature
history (f_t ... f_{t-H+1}; the first frame after `reset` fills it, a step without a new frame
repeats the last f); each agent's observation is assembled by its manifest layout; the actors
give mean actions; they are clipped, the arm part filtered and scaled to joint velocities, the hand
part to joint positions (`dydex.deploy.manifest`); then the safety rules (`dydex.deploy.safety`)
run, and what they did is returned with the command. Guards hold the pose: the arms decelerate to
rest, the hands keep their last targets.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dydex.deploy import safety as S
from dydex.deploy.manifest import Manifest, read_manifest

OBS_PARTS = ("q", "p_target", "f", "tau_f", "q_prev", "arm_cmd") + tuple(
    f"{p}{s}" for p in ("q", "p_target", "f", "tau_f") for s in ("_avg", "_vel")
)
"""Observation parts the runtime knows how to fill (`envs.layout`)."""


def session(path: str | Path, threads: int = 1):
    """An onnxruntime CPU session of one model with `threads` intra-op threads."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def _track(level: np.ndarray, trend: np.ndarray, seen: np.ndarray, w: float, b: float, part: str):
    """One step of `envs.averages`' running average (b = 0) or alpha-beta tracker (b > 0) of one
    part: a frame of f ("f", "tau_f": 8 entries, the last the visible flag) that comes into view or
    leaves it restarts."""
    if b == 0:
        return w * seen + (1.0 - w) * level, trend
    residual = seen - (level + trend)
    new_level, new_trend = level + trend + w * residual, trend + b * residual
    if part in ("f", "tau_f"):
        flip = np.repeat((seen[7::8] > 0.5) != (level[7::8] > 0.5), 8)
        new_level, new_trend = np.where(flip, seen, new_level), np.where(flip, 0.0, new_trend)
    return new_level, new_trend


@dataclass
class Commands:
    """What one runtime step sends to the robot."""

    t: float
    """Time of the step (s)."""
    arm_velocity: dict[str, np.ndarray]
    """Per agent, arm joint-velocity targets (rad/s), manifest `arm_joints` order. Shape: (7,)."""
    hand_position: dict[str, np.ndarray]
    """Per agent, hand joint-position targets (rad), manifest `hand_joints` order. Shape: (6,)."""
    hold: bool
    """A guard held the pose on this step."""
    interventions: dict[str, int] = field(default_factory=dict)
    """Per rule (`safety.RULES`), 1 if it acted on this step, else 0."""


class Runtime:
    """Runs an export on one robot at the control rate, keeping its feature history and filter state.

    Args:
        export: an export folder (`dydex export --out`) or its read `Manifest`.
        safety: the safety limits.
        threads: onnxruntime intra-op threads per model.
    """

    def __init__(self, export: str | Path | Manifest, safety: S.SafetyConfig | None = None, threads: int = 1):
        from dydex.deploy.collision import KinematicRobot

        self.manifest = m = export if isinstance(export, Manifest) else read_manifest(export)
        self.safety = safety or S.SafetyConfig()
        self.agents = m.agents
        self.dt = m.dt
        for a in self.agents:
            unknown = set(m.agent(a)["obs"]) - set(OBS_PARTS)
            if unknown:
                raise ValueError(
                    f"{m.root}: observation parts {sorted(unknown)} of {a!r} are unknown to the runtime"
                )
        self.policies = {name: (p, session(m.file(p), threads)) for name, p in m.data["policies"].items()}
        self.encoder = session(m.file(m.data["encoder"]), threads) if m.feature_mode == "rgb" else None
        cam = m.data.get("camera") or {}
        self.image_shape = (int(cam.get("height", 0)), int(cam.get("width", 0)), 3)
        self.v_max = {a: m.array(a, "v_max") for a in self.agents}
        self.arm_lo = {a: m.array(a, "arm_range")[:, 0] for a in self.agents}
        self.arm_hi = {a: m.array(a, "arm_range")[:, 1] for a in self.agents}
        self.hand_lo = {a: m.array(a, "hand_range")[:, 0] for a in self.agents}
        self.hand_hi = {a: m.array(a, "hand_range")[:, 1] for a in self.agents}
        self.filter = {a: float(m.agent(a)["filter"]) for a in self.agents}
        self.n_arm = {a: len(m.agent(a)["arm_joints"]) for a in self.agents}
        self.n_joints = {a: m.num_joints(a) for a in self.agents}
        self.q_frame_count = {}
        """Per agent whose observation has "q_prev" (`EnvConfig.thrower_history`): its frames."""
        for a in self.agents:
            if "q_prev" in m.agent(a)["obs"]:
                start, stop = m.agent(a)["obs"]["q_prev"]
                self.q_frame_count[a] = (stop - start) // self.n_joints[a]
        self.robot = KinematicRobot(m, detect=self.safety.clearance + 0.05)
        self.totals = dict.fromkeys(S.RULES, 0)
        """Per rule, the steps it acted on since construction."""
        self.steps = 0
        self.reset()

    def clone(self) -> Runtime:
        """A runtime for another robot of the same export: its own history, filter and totals,
        sharing this one's onnxruntime sessions and kinematic copy (calls must not overlap)."""
        other = object.__new__(Runtime)
        other.__dict__.update(self.__dict__)
        other.totals = dict.fromkeys(S.RULES, 0)
        other.steps = 0
        other.reset()
        return other

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Start an episode: empty feature history, arm filter and commands at rest, hands at the
        manifest's hold targets. The intervention totals are kept."""
        m = self.manifest
        self.history: np.ndarray | None = None
        self.last_frame_time: float | None = None
        self.last_t: float | None = None
        self.arm_filter = {a: np.zeros(self.n_arm[a]) for a in self.agents}
        self.last_velocity = {a: np.zeros(self.n_arm[a]) for a in self.agents}
        self.last_hand = {a: m.array(a, "hold_hand") for a in self.agents}
        self.last_q: dict[str, np.ndarray] | None = None
        self.averages: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {a: {} for a in self.agents}
        """Per agent, the running averages (and trends) of its "<part>_avg" ("<part>_vel") parts
        (`EnvConfig.averaged`, `envs.averages`), folded in on every step the policy acts (a held
        step's readings are left out)."""
        self.q_frames: dict[str, np.ndarray] = {}
        """Per agent whose observation has "q_prev" (`EnvConfig.thrower_history`): the joint readings
        of the previous steps, newest first. Shape: (frames, num_joints)."""

    def features(self, frame: np.ndarray) -> np.ndarray:
        """f of one frame: an image (H, W, 3) uint8 through the encoder, or the vector itself.
        Shape: (feature_dim,), float64."""
        if self.encoder is not None:
            image = np.asarray(frame)
            if image.dtype != np.uint8 or image.shape != self.image_shape:
                raise ValueError(
                    f"frame must be a uint8 image of shape {self.image_shape}, "
                    f"got {image.dtype} {image.shape}"
                )
            return self.encoder.run(None, {"image": image[None]})[0][0].astype(np.float64)
        f = np.asarray(frame, dtype=np.float64)
        if f.shape != (self.manifest.feature_dim,):
            raise ValueError(
                f"frame must be the feature vector f of shape ({self.manifest.feature_dim},), got {f.shape}"
            )
        return f

    def _per_agent(self, x, name: str) -> dict[str, np.ndarray]:
        """A joint reading as per-agent arrays: a dict, or one flat array in manifest order."""
        if isinstance(x, dict):
            out = {a: np.asarray(x[a], dtype=np.float64) for a in self.agents}
        else:
            flat = np.asarray(x, dtype=np.float64)
            total = sum(self.n_joints.values())
            if flat.shape != (total,):
                raise ValueError(
                    f"{name} must have shape ({total},) (every agent's joints, manifest order) "
                    f"or be a dict per agent, got {flat.shape}"
                )
            cuts = np.cumsum([self.n_joints[a] for a in self.agents])[:-1]
            out = dict(zip(self.agents, np.split(flat, cuts), strict=True))
        for a, v in out.items():
            if v.shape != (self.n_joints[a],):
                raise ValueError(f"{name}[{a!r}] must have shape ({self.n_joints[a]},), got {v.shape}")
        return out

    # ------------------------------------------------------------------ the step

    def step(
        self,
        frame: np.ndarray | None,
        q,
        qdot,
        p_target: np.ndarray,
        t: float,
        frame_time: float | None = None,
        joint_time: float | None = None,
    ) -> Commands:
        """One control step.

        Args:
            frame: the newest frame (module doc), or None when no frame came.
            q, qdot: observed joint angles (rad) and velocities (rad/s): a dict per agent of
                Shape (num_joints,), or one array of every agent's joints in manifest order.
            p_target: the catch point, world frame (m). Shape: (3,).
            t: the step's time (s), increasing.
            frame_time, joint_time: capture times of the frame and the joint reading (default t).
        """
        if self.last_t is not None and not t > self.last_t:
            raise ValueError(f"t must increase from step to step, got {t} after {self.last_t}")
        q, qdot = self._per_agent(q, "q"), self._per_agent(qdot, "qdot")
        p_target = np.asarray(p_target, dtype=np.float64)
        if p_target.shape != (3,):
            raise ValueError(f"p_target must have shape (3,), got {p_target.shape}")
        acted = dict.fromkeys(S.RULES, 0)
        joint_time = t if joint_time is None else float(joint_time)
        if frame is not None and frame_time is None:
            frame_time = t
        stale = S.stale_input(t, frame_time if frame is not None else None, joint_time, self.safety)
        f = None
        new_frame = frame is not None and not stale and frame_time != self.last_frame_time
        if new_frame:
            f = self.features(frame)
        bad = S.nonfinite_input(*q.values(), *qdot.values(), p_target, f)
        if new_frame and not bad:
            self.last_frame_time = frame_time
            self.history = (
                np.repeat(f[None], self.manifest.history, 0)
                if self.history is None
                else (np.concatenate([f[None], self.history[:-1]]))
            )
        elif self.history is not None:
            self.history = np.concatenate([self.history[:1], self.history[:-1]])
        dog = S.watchdog(t, self.last_frame_time, self.safety)
        acted["nonfinite_input"], acted["stale_input"], acted["watchdog"] = int(bad), int(stale), int(dog)
        hold = bad or stale or dog
        if not S.nonfinite_input(*q.values()):
            self.last_q = q
        if self.last_q is not None:  # an episode's first reading fills every frame (as the env does)
            for a, count in self.q_frame_count.items():
                if a not in self.q_frames:
                    self.q_frames[a] = np.repeat(self.last_q[a][None], count, 0)
        velocity, hand = self._hold() if hold else self._policy(q, p_target)
        for a, frames in self.q_frames.items():
            self.q_frames[a] = np.concatenate([self.last_q[a][None], frames[:-1]])
        velocity, hand = self._apply_rules(velocity, hand, acted)
        for a in self.agents:
            self.last_velocity[a], self.last_hand[a] = velocity[a], hand[a]
            self.arm_filter[a] = velocity[a] / self.v_max[a]
        for k, v in acted.items():
            self.totals[k] += v
        self.steps += 1
        self.last_t = float(t)
        return Commands(float(t), velocity, hand, hold, acted)

    def _hold(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        return {a: np.zeros(self.n_arm[a]) for a in self.agents}, {
            a: self.last_hand[a].copy() for a in self.agents
        }

    def _policy(self, q: dict[str, np.ndarray], p_target: np.ndarray):
        """The policy's commands (physical units) before the safety rules."""
        m = self.manifest
        obs = {}
        for a in self.agents:
            parts = m.agent(a)["obs"]
            o = np.zeros(m.agent(a)["obs_dim"])
            values = {
                "q": q[a],
                "p_target": p_target,
                "f": self.history[0],
                "tau_f": self.history.reshape(-1),
                "arm_cmd": self.arm_filter[a],  # the last command sent, normalised (EnvConfig.command_obs)
            }
            if a in self.q_frames:
                values["q_prev"] = self.q_frames[a].reshape(-1)
            w = float(m.agent(a).get("average_weight", 0.1))
            b = float(m.agent(a).get("average_trend", 0.0))
            for name in parts:
                if name.endswith("_avg"):
                    base = name.removesuffix("_avg")
                    seen = values[base]
                    prev = self.averages[a].get(base)
                    zero = np.zeros_like(seen)
                    level, trend = (seen, zero) if prev is None else _track(*prev, seen, w, b, base)
                    self.averages[a][base] = (level, trend)
                    values[name], values[f"{base}_vel"] = level, trend
            for name, (start, stop) in parts.items():
                if name in values:
                    o[start:stop] = values[name]
            obs[a] = o
        actions = {}
        for entry, sess in self.policies.values():
            x = np.concatenate([obs[a] for a in entry["obs"]]).astype(np.float32)
            y = sess.run(None, {"obs": x[None]})[0][0].astype(np.float64)
            dims = [max(s[1] for s in m.agent(a)["action"].values()) for a in entry["actions"]]
            actions |= dict(zip(entry["actions"], np.split(y, np.cumsum(dims)[:-1]), strict=True))
        velocity, hand = {}, {}
        for a in self.agents:
            act = np.clip(actions[a], -1.0, 1.0)
            arm, hd = m.agent(a)["action"]["arm"], m.agent(a)["action"]["hand"]
            w = self.filter[a]
            # The arm command filter (EnvConfig.action_filter): cmd_t = w a_t + (1 - w) cmd_{t-1}.
            cmd = (
                w * act[arm[0] : arm[1]] + (1.0 - w) * self.arm_filter[a] if w < 1.0 else act[arm[0] : arm[1]]
            )
            velocity[a] = cmd * self.v_max[a]  # Eq. 1: qdot_d = a * v_max
            lo, hi = self.hand_lo[a], self.hand_hi[a]
            hand[a] = lo + (act[hd[0] : hd[1]] + 1.0) * 0.5 * (hi - lo)  # q_d in the joint's range
        return velocity, hand

    def _apply_rules(self, velocity, hand, acted: dict[str, int]):
        """The command rules in order (`safety.COMMAND_RULES`); each one that changes a command
        counts. With `SafetyConfig.enforce` off (shadow mode) they are counted, not applied."""
        cfg = self.safety

        def rule(name: str, value: np.ndarray, result: tuple[np.ndarray, bool]) -> np.ndarray:
            acted[name] |= int(result[1])
            return result[0] if cfg.enforce else value

        q = self.last_q
        if q is not None:
            for a in self.agents:
                arm_q = q[a][: self.n_arm[a]]
                margin = S.joint_margin(velocity[a], arm_q, self.arm_lo[a], self.arm_hi[a], cfg.joint_margin)
                velocity[a] = rule("joint_margin", velocity[a], margin)
            if any(np.any(velocity[a] != 0) for a in self.agents):
                now = self.robot.distances(q)
                ahead = {a: q[a].copy() for a in self.agents}
                for a in self.agents:
                    ahead[a][: self.n_arm[a]] += velocity[a] * cfg.horizon
                predicted = self.robot.distances(ahead)
                for k, a in enumerate(self.agents):
                    stop = S.self_collision(velocity[a], now[k], predicted[k], cfg.clearance)
                    velocity[a] = rule("self_collision", velocity[a], stop)
        for a in self.agents:
            limit = cfg.velocity_scale * self.v_max[a]
            velocity[a] = rule("velocity_limit", velocity[a], S.velocity_limit(velocity[a], limit))
            a_max = self.v_max[a] / cfg.accel_time
            accel = S.acceleration_limit(velocity[a], self.last_velocity[a], a_max, self.dt)
            velocity[a] = rule("acceleration_limit", velocity[a], accel)
            hand[a] = rule(
                "hand_range",
                hand[a],
                S.hand_range(hand[a], self.hand_lo[a], self.hand_hi[a], self.last_hand[a]),
            )
        return velocity, hand
