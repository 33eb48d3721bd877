"""The handover task as a batched two-agent Dec-POMDP (paper §III-A), Isaac-Lab-DirectMARLEnv style.

Agents `thrower` (right arm + hand) and `catcher` (left arm + hand) act together; they share one
reward. Every array is `(num_envs, ...)`; per-agent data is a dict keyed by agent name. Finished
envs reset automatically inside `step`; their last observation is kept in `info["final_obs"]`.

Objects: each object has its own compiled scene and `BatchedSim`; env i simulates object
i mod K. A step loops over the K objects (K <= 18), never over envs.

Action (Eq. 1), 13 per agent in [-1, 1] (values outside are clipped, as the space's bounds say):
    arm  (7): qdot_d = a * vmax_j, vmax_j the actuator's velocity limit (8 / 10 / 12 rad/s for
              shoulder / elbow / wrist)
    hand (6): q_d = lo_j + (a + 1) / 2 * (hi_j - lo_j), the joint's range
    optionally, the arm targets pass through a first-order low-pass (EnvConfig.action_filter).
Observation (Eq. 2-3): thrower {q_throw (13), p_target (3), f_t (8)} = 24;
    catcher {q_catch (13), p_target (3), f_t ... f_{t-5} (48)} = 64. q: the 7 arm and 6 actuated
    hand joint angles (radians); p_target: world frame (metres).
State (Eq. 4): both observations, qdot_throw (13), qdot_catch (13), p_obj (3), v_obj (3) = 120.

`info` of a step: reward_terms, failures (counts) and failure_masks, unstable(_mask), done, hit,
success, contact ({"catcher", "thrower"}: hand-object contact after the step), catch_start (the
curriculum's flag), episode_length, and on any done final_obs and final_state.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from gymnasium import spaces

from dydex.assets.objects import resolve_objects
from dydex.assets.scene import Scene, build_scene
from dydex.envs.config import EnvConfig
from dydex.envs.features import FEATURE_DIM, GeometricFeatures, make_feature_source, object_visible
from dydex.envs.randomization import DomainRandomizer
from dydex.envs.rewards import reward_terms
from dydex.sim.batched import BatchedSim

AGENTS = ("thrower", "catcher")
ACTION_DIM = 13
# Model fields the domain randomiser writes per env (saved with the env's state).
RANDOMIZED_FIELDS = (
    "body_mass",
    "body_inertia",
    "geom_rgba",
    "actuator_gainprm",
    "actuator_biasprm",
    "dof_damping",
    "geom_solref",
    "geom_friction",
)
FAILURES = ("object_fell", "catcher_off_target", "palms_too_close", "unintended_contact", "out_of_view")


def success_mask(
    truncated: np.ndarray, catcher_contact: np.ndarray, thrower_contact: np.ndarray
) -> np.ndarray:
    """Success (paper §IV): the episode reached its time-out with no failure and, at that last step,
    the catcher's hand holds the object and the thrower's does not. Each Shape: (num_envs,) bool."""
    return (
        np.asarray(truncated, bool) & np.asarray(catcher_contact, bool) & ~np.asarray(thrower_contact, bool)
    )


@dataclass
class _Group:
    """The envs simulating one object."""

    scene: Scene
    sim: BatchedSim
    env_ids: np.ndarray  # global env indices, Shape: (n,)
    dr: DomainRandomizer


class _Indices:
    """Model addresses of one agent, resolved once (identical across objects' scenes)."""

    def __init__(self, model: mujoco.MjModel, scene: Scene, agent: str) -> None:
        side = scene.robot.agent(agent)
        joints = [model.joint(j).id for j in side.joints]
        self.qpos = model.jnt_qposadr[joints]
        self.qvel = model.jnt_dofadr[joints]
        self.actuators = np.array([model.actuator(a).id for a in side.actuators])
        lo, hi = model.actuator_ctrlrange[self.actuators].T
        self.arm = np.arange(7)
        self.hand = np.arange(7, ACTION_DIM)
        self.ctrl_lo, self.ctrl_hi = lo, hi
        self.palm_site = model.site(side.palm_site).id
        self.arm_qpos = model.jnt_qposadr[[model.joint(j).id for j in side.arm_joints]]


class HandoverEnv:
    """Batched bimanual throw-and-catch.

    Args:
        cfg: the environment config.
        seed: seed of the env's generator (used until `reset(seed=...)` reseeds it).
    """

    possible_agents = AGENTS

    def __init__(self, cfg: EnvConfig | None = None, seed: int = 0) -> None:
        self.cfg = cfg or EnvConfig()
        self.num_envs = self.cfg.num_envs
        self.objects = resolve_objects(self.cfg.objects)
        self.agents = list(AGENTS)
        self.rng = np.random.default_rng(seed)
        self._groups: list[_Group] = []
        self.object_index = np.arange(self.num_envs) % len(self.objects)
        threads = self.cfg.num_threads
        for k, obj in enumerate(self.objects):
            ids = np.flatnonzero(self.object_index == k)
            if ids.size == 0:
                continue
            scene = build_scene(obj)
            sim = BatchedSim(scene.model, len(ids), threads, bind=_BIND)
            self._groups.append(_Group(scene, sim, ids, DomainRandomizer(self.cfg.randomization, sim, scene)))
        scene0 = self._groups[0].scene
        model0 = scene0.model
        self.scene = scene0
        self._idx = {a: _Indices(model0, scene0, a) for a in AGENTS}
        self._robot_dofs = np.concatenate(
            [
                model0.jnt_dofadr[[model0.joint(j).id for j in s.arm_joints + s.hand_joints]]
                for s in scene0.robot.sides.values()
            ]
        )
        obj_joint = model0.joint(scene0.object_joint).id
        self._obj_qpos = model0.jnt_qposadr[obj_joint]
        self._obj_qvel = model0.jnt_dofadr[obj_joint]
        self._obj_body = model0.body(scene0.object_body).id
        self._camera = model0.camera(scene0.robot.camera).id
        self._target_mocap = model0.body_mocapid[model0.body(scene0.target_body).id]
        self._grasp_key = model0.key(scene0.grasp_key).id
        self.physics_dt = model0.opt.timestep
        self.step_dt = self.physics_dt * self.cfg.decimation
        self.max_episode_length = int(round(self.cfg.episode_length_s / self.step_dt))
        if self.max_episode_length < 1:
            raise ValueError(
                f"EnvConfig.episode_length_s must be at least one control step ({self.step_dt:.4f} s), "
                f"got {self.cfg.episode_length_s}"
            )

        fovy = float(model0.cam_fovy[self._camera])
        # Always computed: the out-of-view failure reads its visibility flag whatever f is.
        self.geometric_features = GeometricFeatures(self.objects, fovy)
        self.feature_source = make_feature_source(self.cfg.feature_source, self)

        obs_dims = {"thrower": 13 + 3 + FEATURE_DIM, "catcher": 13 + 3 + FEATURE_DIM * self.cfg.history}
        self.observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, shape=(d,), dtype=np.float64) for a, d in obs_dims.items()
        }
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float64) for a in AGENTS}
        self.state_space = spaces.Box(
            -np.inf, np.inf, shape=(sum(obs_dims.values()) + 13 + 13 + 3 + 3,), dtype=np.float64
        )

        n = self.num_envs
        self.episode_length = np.zeros(n, dtype=np.int64)
        self.target = np.zeros((n, 3))
        self.hit = np.zeros(n, dtype=bool)
        self.history = np.zeros((n, self.cfg.history, FEATURE_DIM))
        # The geometric features' history when the env's own source is another (e.g. rgb): the
        # privileged observations a teacher trained on geometric features acts on (distillation).
        self.geometric_history = (
            None if self.feature_source is self.geometric_features else self.history.copy()
        )
        self.obs_bias = {a: np.zeros((n, obs_dims[a])) for a in AGENTS}
        self.action_bias = {a: np.zeros((n, ACTION_DIM)) for a in AGENTS}
        self.background_noise = np.zeros(n, dtype=bool)
        self.catch_start = np.zeros(n, dtype=bool)
        # Filtered arm commands (normalised), per agent; see EnvConfig.action_filter.
        self.arm_command = {a: np.zeros((n, len(self._idx[a].arm))) for a in AGENTS}
        self._palm_grasp = [self._palm_grasp_pose(g) for g in self._groups]
        self.unstable_count = 0
        self._obs: dict[str, np.ndarray] | None = None
        self._cache: dict[str, np.ndarray] | None = None

    def _palm_grasp_pose(self, g: _Group) -> tuple[np.ndarray, np.ndarray]:
        """The object's pose in the thrower's palm-site frame at the grasp keyframe, mirrored across
        the palm's lateral axis for the catcher: (offset (3,), rotation (3, 3)) in the palm frame."""
        data = g.sim.get_data(0)
        mujoco.mj_resetDataKeyframe(g.sim.model, data, self._grasp_key)
        mujoco.mj_forward(g.sim.model, data)
        site = self._idx["thrower"].palm_site
        rot = data.site_xmat[site].reshape(3, 3)
        offset = rot.T @ (data.xpos[self._obj_body] - data.site_xpos[site])
        offset[1] = -offset[1]  # the palm's y axis is lateral (thumb side): mirrored for the other hand
        return offset, rot.T @ data.xmat[self._obj_body].reshape(3, 3)

    def _place_in_catcher_palm(self, g: _Group, k: int, local: np.ndarray) -> None:
        """Move the object of the given envs of group k into the catcher's palm, at rest."""
        offset, rel = self._palm_grasp[k]
        model = g.sim.model
        site = self._idx["catcher"].palm_site
        pos = g.sim.data("site_xpos")[local, site]
        # site_xmat is not bound (not read per step): the palm body's frame times the site's own.
        local_rot = np.empty(9)
        mujoco.mju_quat2Mat(local_rot, model.site_quat[site])
        body_rot = g.sim.data("xmat")[local, model.site_bodyid[site]].reshape(-1, 3, 3)
        rot = body_rot @ local_rot.reshape(3, 3)
        qpos, qvel = g.sim.qpos, g.sim.qvel
        adr, vdr = self._obj_qpos, self._obj_qvel
        for j, e in enumerate(local):
            qpos[e, adr : adr + 3] = pos[j] + rot[j] @ offset
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, (rot[j] @ rel).reshape(-1))
            qpos[e, adr + 3 : adr + 7] = quat
            qvel[e, vdr : vdr + 6] = 0.0
        g.sim.forward(local)

    # ------------------------------------------------------------------ gathering

    def _gather(self, field: str, cols=None) -> np.ndarray:
        """A bound sim field for all envs in global order. Shape: (num_envs, ...).

        Inside `step`, between the physics and the resets, each field is gathered once.
        """
        if self._cache is not None and cols is None:
            if field not in self._cache:
                self._cache[field] = self._gather_now(field)
            return self._cache[field]
        return self._gather_now(field, cols)

    def _gather_now(self, field: str, cols=None) -> np.ndarray:
        first = self._groups[0].sim.data(field)
        shape = first.shape[1:] if cols is None else first[:, cols].shape[1:]
        out = np.empty((self.num_envs, *shape))
        for g in self._groups:
            arr = g.sim.data(field)
            out[g.env_ids] = arr if cols is None else arr[:, cols]
        return out

    def _sensor(self, name: str) -> np.ndarray:
        out = np.empty(self.num_envs)
        for g in self._groups:
            out[g.env_ids] = g.sim.contact_count(name)
        return out

    @property
    def object_pos(self) -> np.ndarray:
        """Object position, world frame, metres. Shape: (num_envs, 3)."""
        return self._gather("xpos")[:, self._obj_body]

    @property
    def object_mat(self) -> np.ndarray:
        """Object orientation (object-to-world). Shape: (num_envs, 3, 3)."""
        return self._gather("xmat")[:, self._obj_body].reshape(-1, 3, 3)

    @property
    def camera_pos(self) -> np.ndarray:
        return self._gather("cam_xpos")[:, self._camera]

    @property
    def camera_mat(self) -> np.ndarray:
        return self._gather("cam_xmat")[:, self._camera].reshape(-1, 3, 3)

    def palm_pos(self, agent: str) -> np.ndarray:
        """An agent's palm-site position, world frame. Shape: (num_envs, 3)."""
        return self._gather("site_xpos")[:, self._idx[agent].palm_site]

    # ------------------------------------------------------------------ API

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset every env. Returns the observations, per agent (num_envs, obs_dim)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._reset_idx(np.arange(self.num_envs))
        self._obs = self._observations()
        return self._obs

    def state(self) -> np.ndarray:
        """Critic state (Eq. 4). Shape: (num_envs, 120)."""
        if self._obs is None:
            raise RuntimeError("HandoverEnv.state() needs the observations: call reset() first")
        obs = self._obs
        qvel = self._gather("qvel")
        parts = [obs["thrower"], obs["catcher"]]
        parts += [qvel[:, self._idx[a].qvel] for a in AGENTS]
        parts += [self.object_pos, qvel[:, self._obj_qvel : self._obj_qvel + 3]]
        return np.concatenate(parts, axis=1)

    def step(self, actions: dict[str, np.ndarray]):
        """Advance one control step (decimation physics steps).

        Args:
            actions: per agent, Shape: (num_envs, 13), normalised to [-1, 1].
        Returns:
            obs, rewards, terminated, truncated, info: dicts per agent of (num_envs, ...) arrays
            (rewards, terminated and truncated are the same for both agents: a shared task).
        """
        ctrl = self._actions_to_ctrl(actions)
        for g in self._groups:
            g.sim.step(ctrl[g.env_ids], nstep=self.cfg.decimation)
        self._cache = {}
        self.episode_length += 1

        unstable = np.zeros(self.num_envs, dtype=bool)
        for g in self._groups:
            unstable[g.env_ids] = g.sim.unstable()

        f_geo = self.geometric_features(self)
        features = f_geo if self.feature_source is self.geometric_features else self.feature_source(self)
        self.history = np.concatenate([features[:, None], self.history[:, :-1]], axis=1)
        if self.geometric_history is not None:
            self.geometric_history = np.concatenate([f_geo[:, None], self.geometric_history[:, :-1]], axis=1)

        obj_pos = self.object_pos
        catcher_palm, thrower_palm = self.palm_pos("catcher"), self.palm_pos("thrower")
        contact_left = self._sensor(Scene.hand_object_sensor("catcher")) > 0
        self.hit |= contact_left
        qvel = self._gather("qvel")
        torque = self._gather("qfrc_actuator")[:, self._robot_dofs]
        terms = reward_terms(
            self.cfg.reward,
            l_target=np.linalg.norm(obj_pos - self.target, axis=1),
            l_obj=np.linalg.norm(obj_pos - catcher_palm, axis=1),
            l_hand=np.linalg.norm(thrower_palm - catcher_palm, axis=1),
            contact_left=contact_left,
            torque=torque,
            qvel=qvel[:, self._robot_dofs],
        )
        reward = sum(terms.values())

        # A diverged env was reset by MuJoCo to the model defaults: its state says nothing about the
        # task, so it counts as unstable only, with zero reward.
        failures = {
            k: v & ~unstable
            for k, v in self.failure_masks(obj_pos, catcher_palm, thrower_palm, f_geo).items()
        }
        failed = np.zeros(self.num_envs, dtype=bool)
        for mask in failures.values():
            failed |= mask
        terminated = failed | unstable
        truncated = (self.episode_length >= self.max_episode_length) & ~terminated
        thrower_contact = self._sensor(Scene.hand_object_sensor("thrower")) > 0
        success = success_mask(truncated, contact_left, thrower_contact)
        terms = {k: np.where(unstable, 0.0, v) for k, v in terms.items()}
        reward = np.where(unstable, 0.0, reward)

        obs = self._observations()
        done = terminated | truncated
        info: dict = {
            "reward_terms": terms,
            "failures": {k: int(v.sum()) for k, v in failures.items()},
            "failure_masks": failures,
            "unstable": int(unstable.sum()),
            "unstable_mask": unstable,
            "done": done,
            "hit": self.hit.copy(),
            "success": success,
            "contact": {"catcher": contact_left, "thrower": thrower_contact},
            "catch_start": self.catch_start.copy(),
            "episode_length": self.episode_length.copy(),
        }
        self.unstable_count += int(unstable.sum())
        if done.any():
            info["final_obs"] = {a: o.copy() for a, o in obs.items()}
            info["final_state"] = self.state_from(obs)
            ids = np.flatnonzero(done)
            self._cache = None
            self._reset_idx(ids)
            fresh = self._observations()
            for a in AGENTS:
                obs[a][ids] = fresh[a][ids]
        self._obs = obs
        self._cache = None
        rewards = {a: reward.copy() for a in AGENTS}
        return (
            obs,
            rewards,
            {a: terminated.copy() for a in AGENTS},
            {a: truncated.copy() for a in AGENTS},
            info,
        )

    def hold_action(self) -> dict[str, np.ndarray]:
        """Normalised actions that hold the grasp keyframe: arms still, hands at the keyframe targets.

        Per agent, Shape: (num_envs, 13). The "no throw" action.
        """
        key_ctrl = self.scene.model.key_ctrl[self._grasp_key]
        out = {}
        for agent in AGENTS:
            idx = self._idx[agent]
            a = np.zeros(ACTION_DIM)
            lo, hi = idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]
            a[idx.hand] = 2.0 * (key_ctrl[idx.actuators[idx.hand]] - lo) / (hi - lo) - 1.0
            out[agent] = np.tile(a, (self.num_envs, 1))
        return out

    def privileged_observations(self) -> dict[str, np.ndarray]:
        """The current observations with f (and the catcher's history of it) from the geometric source,
        unrendered and exact, in place of the env's own source: what a teacher trained on geometric
        features acts on while a student learns from the rendered ones. The same noise and bias as
        the observations. Per agent, Shape: (num_envs, obs_dim)."""
        if self._obs is None:
            raise RuntimeError("HandoverEnv.privileged_observations() needs reset() first")
        out = {a: o.copy() for a, o in self._obs.items()}
        if self.geometric_history is None:
            return out
        n = self.num_envs
        own = {"thrower": self.history[:, 0], "catcher": self.history.reshape(n, -1)}
        geo = {"thrower": self.geometric_history[:, 0], "catcher": self.geometric_history.reshape(n, -1)}
        f = slice(13 + 3, None)  # obs = (q 13, p_target 3, f ...)
        for a in AGENTS:
            out[a][:, f] += geo[a] - own[a]
        return out

    def state_from(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The critic state for given observations and the current physics. Shape: (num_envs, 120)."""
        saved, self._obs = self._obs, obs
        try:
            return self.state()
        finally:
            self._obs = saved

    def state_dict(self) -> dict:
        """Everything needed to continue exactly where the env is: physics, randomised parameters,
        episode bookkeeping, the generator. Restored by `load_state_dict`."""
        groups = []
        for g in self._groups:
            params = {}
            for name in RANDOMIZED_FIELDS:
                values = g.sim.batch.expanded(name)
                if values is not None:
                    params[name] = np.array(values)
            groups.append({"state": g.sim.get_state(), "params": params})
        arrays = {
            k: getattr(self, k).copy()
            for k in ("episode_length", "target", "hit", "history", "background_noise", "catch_start")
        }
        if self.geometric_history is not None:
            arrays["geometric_history"] = self.geometric_history.copy()
        return {
            "groups": groups,
            "arrays": arrays,
            "obs_bias": {a: v.copy() for a, v in self.obs_bias.items()},
            "action_bias": {a: v.copy() for a, v in self.action_bias.items()},
            "arm_command": {a: v.copy() for a, v in self.arm_command.items()},
            "obs": None if self._obs is None else {a: v.copy() for a, v in self._obs.items()},
            "rng": self.rng.bit_generator.state,
            "unstable_count": self.unstable_count,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a `state_dict` taken from an env of the same config."""
        if len(state["groups"]) != len(self._groups):
            raise ValueError(
                f"state_dict holds {len(state['groups'])} object groups, this env has {len(self._groups)}: "
                "it was saved from an env with other objects or num_envs"
            )
        for g, saved in zip(self._groups, state["groups"], strict=True):
            for name, values in saved["params"].items():
                g.sim.expand(name)[...] = values
            if saved["params"]:
                g.sim.set_const()
            g.sim.set_state(saved["state"])
        for k, v in state["arrays"].items():
            getattr(self, k)[...] = v
        for a in AGENTS:
            self.obs_bias[a][...] = state["obs_bias"][a]
            self.action_bias[a][...] = state["action_bias"][a]
            if "arm_command" in state:
                self.arm_command[a][...] = state["arm_command"][a]
        self._obs = None if state["obs"] is None else {a: v.copy() for a, v in state["obs"].items()}
        self.rng.bit_generator.state = state["rng"]
        self.unstable_count = state["unstable_count"]

    def close(self) -> None:
        close = getattr(self.feature_source, "close", None)
        if close is not None:
            close()
        self._groups.clear()

    # ------------------------------------------------------------------ internals

    def _actions_to_ctrl(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        ctrl = np.zeros((self.num_envs, self._groups[0].sim.model.nu))
        noise = self.cfg.randomization
        unknown = sorted(set(actions) - set(AGENTS))
        if unknown:
            raise KeyError(f"actions must hold exactly the agents {AGENTS}, got unknown {unknown}")
        for agent in AGENTS:
            if agent not in actions:
                raise KeyError(f"actions must hold an entry for every agent {AGENTS}, missing {agent!r}")
            a = np.asarray(actions[agent], dtype=np.float64)
            if a.shape != (self.num_envs, ACTION_DIM):
                raise ValueError(
                    f"actions[{agent!r}] must have shape {(self.num_envs, ACTION_DIM)}, got {a.shape}"
                )
            if not np.all(np.isfinite(a)):
                raise ValueError(f"actions[{agent!r}] holds NaN or Inf")
            if noise.enabled and noise.action_noise_std > 0:
                a = a + self.rng.normal(0.0, noise.action_noise_std, a.shape)
            a = np.clip(a + self.action_bias[agent], -1.0, 1.0)
            idx = self._idx[agent]
            w = self.cfg.action_filter[AGENTS.index(agent)]
            if w < 1.0:
                self.arm_command[agent] = w * a[:, idx.arm] + (1.0 - w) * self.arm_command[agent]
                a = a.copy()
                a[:, idx.arm] = self.arm_command[agent]
            lo, hi = idx.ctrl_lo, idx.ctrl_hi
            value = np.empty_like(a)
            value[:, idx.arm] = a[:, idx.arm] * hi[idx.arm]
            value[:, idx.hand] = lo[idx.hand] + (a[:, idx.hand] + 1.0) * 0.5 * (hi[idx.hand] - lo[idx.hand])
            ctrl[:, idx.actuators] = value
        return ctrl

    def failure_masks(
        self, obj_pos=None, catcher_palm=None, thrower_palm=None, f_geo=None
    ) -> dict[str, np.ndarray]:
        """The five failure conditions (§III-A.4) at the current state. Each Shape: (num_envs,) bool.

        The arguments, if given, are the current values the caller already computed.
        """
        cfg = self.cfg
        obj_pos = self.object_pos if obj_pos is None else obj_pos
        catcher_palm = self.palm_pos("catcher") if catcher_palm is None else catcher_palm
        thrower_palm = self.palm_pos("thrower") if thrower_palm is None else thrower_palm
        f_geo = self.geometric_features(self) if f_geo is None else f_geo
        visible = getattr(self.feature_source, "visible", None)
        unintended = np.zeros(self.num_envs, dtype=bool)
        for agent in AGENTS:
            unintended |= self._sensor(Scene.arm_any_sensor(agent)) > self._sensor(
                Scene.arm_object_sensor(agent)
            )
        return {
            "object_fell": obj_pos[:, 2] < cfg.min_object_height,
            "catcher_off_target": np.linalg.norm(catcher_palm - self.target, axis=1)
            > cfg.max_target_distance,
            "palms_too_close": np.linalg.norm(thrower_palm - catcher_palm, axis=1) < cfg.min_palm_distance,
            "unintended_contact": unintended,
            # In rgb mode the segmentation mask of the rendered frame says whether the object is seen.
            "out_of_view": ~(object_visible(f_geo) if visible is None else visible),
        }

    def _observations(self) -> dict[str, np.ndarray]:
        qpos = self._gather("qpos")
        f_now = self.history[:, 0]
        n = self.num_envs
        obs = {
            "thrower": np.concatenate([qpos[:, self._idx["thrower"].qpos], self.target, f_now], axis=1),
            "catcher": np.concatenate(
                [qpos[:, self._idx["catcher"].qpos], self.target, self.history.reshape(n, -1)], axis=1
            ),
        }
        noise = self.cfg.randomization
        for a in AGENTS:
            obs[a] = obs[a] + self.obs_bias[a]
            if noise.enabled and noise.obs_noise_std > 0:
                obs[a] = obs[a] + self.rng.normal(0.0, noise.obs_noise_std, obs[a].shape)
        return obs

    def _reset_idx(self, env_ids: np.ndarray) -> None:
        """Reset the given envs: grasp keyframe, joint noise, new target, randomisation, fresh history."""
        cfg, rng = self.cfg, self.rng
        env_ids = np.asarray(env_ids, dtype=np.int64)
        self.target[env_ids] = rng.uniform(cfg.target_low, cfg.target_high, size=(len(env_ids), 3))
        self.catch_start[env_ids] = (
            rng.random(len(env_ids)) < cfg.catch_start_prob if cfg.catch_start_prob else False
        )
        for k, g in enumerate(self._groups):
            mask = np.isin(g.env_ids, env_ids)
            local = np.flatnonzero(mask)
            if local.size == 0:
                continue
            # One mj_forward per reset: after the keyframe, the parameters and the joint noise.
            g.sim.reset(local, keyframe=self._grasp_key, forward=False)
            g.dr.apply(local, rng, forward=False)
            qpos = g.sim.qpos
            for agent, scale in (("catcher", 1.0), ("thrower", 0.1)):
                adr = self._idx[agent].arm_qpos
                qpos[local[:, None], adr] += (
                    rng.uniform(-1, 1, size=(local.size, adr.size)) * cfg.joint_noise * scale
                )
            g.sim.data("mocap_pos")[local, self._target_mocap] = self.target[g.env_ids[local]]
            g.sim.forward(local)
            caught = local[self.catch_start[g.env_ids[local]]]
            if caught.size:
                self._place_in_catcher_palm(g, k, caught)
        n = len(env_ids)
        noise = cfg.randomization
        for a in AGENTS:
            dim = self.obs_bias[a].shape[1]
            self.obs_bias[a][env_ids] = (
                rng.normal(0.0, noise.obs_bias_std, (n, dim)) if noise.enabled else 0.0
            )
            self.action_bias[a][env_ids] = (
                rng.normal(0.0, noise.action_bias_std, (n, ACTION_DIM)) if noise.enabled else 0.0
            )
        # Drawn here, applied by the RGB renderer: background pixel noise for this episode.
        self.background_noise[env_ids] = (rng.random(n) < noise.background_prob) if noise.enabled else False
        self.episode_length[env_ids] = 0
        for a in AGENTS:
            self.arm_command[a][env_ids] = 0.0
        self.hit[env_ids] = False
        self.history[env_ids] = self.feature_source(self, env_ids)[:, None, :]
        if self.geometric_history is not None:
            self.geometric_history[env_ids] = self.geometric_features(self, env_ids)[:, None, :]


_BIND = (
    "qpos",
    "qvel",
    "ctrl",
    "time",
    "qacc",
    "sensordata",
    "xpos",
    "xmat",
    "site_xpos",
    "cam_xpos",
    "cam_xmat",
    "qfrc_actuator",
    "mocap_pos",
)
