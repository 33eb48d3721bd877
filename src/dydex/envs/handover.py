"""The handover task as a batched two-agent Dec-POMDP (paper §III-A), Isaac-Lab-DirectMARLEnv style.

Agents `thrower` (right arm + hand) and `catcher` (left arm + hand) act together; they share one
reward. Every array is `(num_envs, ...)`; per-agent data is a dict keyed by agent name. The
batched-env machinery (decimation, auto-reset, final obs, bookkeeping) is `envs.base`; the physics
of the K objects is `envs.groups`; this module holds the task's hooks.

Action (Eq. 1), 13 per agent in [-1, 1] (values outside are clipped, as the space's bounds say):
    arm  (7): qdot_d = a * vmax_j, vmax_j the actuator's velocity limit (8 / 10 / 12 rad/s for
              shoulder / elbow / wrist)
    hand (6): q_d = lo_j + (a + 1) / 2 * (hi_j - lo_j), the joint's range
    optionally, the arm targets pass through a first-order low-pass (EnvConfig.action_filter).
Observation (Eq. 2-3) and state (Eq. 4): named parts, `env.layout` (see `envs.layout`). By default
    thrower {q_throw (13), p_target (3), f_t (8)} = 24; catcher {q_catch (13), p_target (3),
    f_t ... f_{t-5} (48)} = 64; state {both observations, qdot_throw (13), qdot_catch (13),
    p_obj (3), v_obj (3)} = 120. q: the 7 arm and 6 actuated hand joint angles (radians);
    p_target: world frame (metres).

`info` of a step: reward_terms, failures (counts) and failure_masks, unstable(_mask), done, hit,
success, contact ({"catcher", "thrower"}: hand-object contact after the step), catch_start (the
curriculum's flag), episode_length, and on any done final_obs and final_state.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from dydex.assets.objects import resolve_objects
from dydex.envs import privileged, terminations
from dydex.envs.base import BatchedMARLEnv
from dydex.envs.config import EnvConfig
from dydex.envs.features import FEATURE_DIM, GeometricFeatures, make_feature_source
from dydex.envs.grasp import palm_grasp_pose, place_in_palm
from dydex.envs.groups import RANDOMIZED_FIELDS, AgentIndices, ObjectGroups, ObjectIndices
from dydex.envs.joint_history import JointHistories
from dydex.envs.layout import AGENTS, layout_for
from dydex.envs.observation_noise import ObservationNoise
from dydex.envs.rewards import reward_terms
from dydex.envs.terminations import hand_touches, success_mask

ACTION_DIM = 13
"""Action entries per agent of the default robot (7 arm + 6 hand); `env.layout.action` is exact."""
FAILURES = ("object_fell", "catcher_off_target", "palms_too_close", "unintended_contact", "out_of_view")
__all__ = ["ACTION_DIM", "AGENTS", "FAILURES", "RANDOMIZED_FIELDS", "HandoverEnv", "success_mask"]


class HandoverEnv(BatchedMARLEnv):
    """Batched bimanual throw-and-catch.

    Args:
        cfg: the environment config.
        seed: seed of the env's generator (used until `reset(seed=...)` reseeds it).

    Public surface for tools (never the private fields): `layout` (named observation, state and
    action parts), `groups` (per-object scene, simulation and env ids; `groups.locate(i)`),
    `indices[agent]` (model addresses), `object_indices`, `gather(field)`, `contact_count(sensor)`,
    `object_pos / object_vel / object_mat`, `palm_pos(agent)`, `palm_grasp`, `last_obs`.
    """

    possible_agents = AGENTS

    def __init__(self, cfg: EnvConfig | None = None, seed: int = 0) -> None:
        self.cfg = cfg or EnvConfig()
        self.objects = resolve_objects(self.cfg.objects)
        self.agents = list(AGENTS)
        cfg = self.cfg
        self.groups = ObjectGroups(
            self.objects, cfg.num_envs, cfg.num_threads, cfg.sim_backend, cfg.randomization
        )
        """The per-object groups (scene, simulation, env ids, randomiser)."""
        self.object_index = self.groups.object_index
        """Index into `objects` of each env's object. Shape: (num_envs,) int."""
        scene0 = self.groups[0].scene
        model0 = scene0.model
        super().__init__(cfg.num_envs, cfg.decimation, model0.opt.timestep, cfg.episode_length_s, seed)
        self.scene = scene0
        self.layout = layout_for(cfg, scene0.robot)
        """Named parts of every observation, of the state and of the actions (`envs.layout`)."""
        self.indices = {a: AgentIndices(model0, scene0, a, self.layout.action[a]) for a in AGENTS}
        """Per agent, its model addresses (`AgentIndices`)."""
        self.object_indices = ObjectIndices.of(model0, scene0)
        self._robot_dofs = np.concatenate(
            [
                model0.jnt_dofadr[[model0.joint(j).id for j in s.arm_joints + s.hand_joints]]
                for s in scene0.robot.sides.values()
            ]
        )
        self._camera = model0.camera(scene0.robot.camera).id
        self._target_mocap = model0.body_mocapid[model0.body(scene0.target_body).id]
        self.grasp_key = model0.key(scene0.grasp_key).id
        """Id of the grasp keyframe every episode starts from."""

        fovy = float(model0.cam_fovy[self._camera])
        # Always computed: the out-of-view failure reads its visibility flag whatever f is.
        self.geometric_features = GeometricFeatures(self.objects, fovy)
        self.feature_source = make_feature_source(cfg.feature_source, self)

        lay = self.layout
        self.observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, shape=(lay.obs[a].dim,), dtype=np.float64) for a in AGENTS
        }
        self.action_spaces = {
            a: spaces.Box(-1.0, 1.0, shape=(lay.action[a].dim,), dtype=np.float64) for a in AGENTS
        }
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(lay.state.dim,), dtype=np.float64)

        n = self.num_envs
        self.target = np.zeros((n, 3))
        self.hit = np.zeros(n, dtype=bool)
        self.history = np.zeros((n, cfg.history, FEATURE_DIM))
        # The geometric features' history when the env's own source is another (e.g. rgb): the
        # privileged observations a teacher trained on geometric features acts on (distillation).
        self.geometric_history = (
            None if self.feature_source is self.geometric_features else self.history.copy()
        )
        self.obs_bias = {a: np.zeros((n, lay.obs[a].dim)) for a in AGENTS}
        self.obs_noise = ObservationNoise(cfg.randomization, lay, self.history)
        self.action_bias = {a: np.zeros((n, lay.action[a].dim)) for a in AGENTS}
        self.background_noise = np.zeros(n, dtype=bool)
        self.catch_start = np.zeros(n, dtype=bool)
        # Filtered arm commands (normalised), per agent; see EnvConfig.action_filter.
        self.arm_command = {a: np.zeros((n, len(self.indices[a].arm))) for a in AGENTS}
        thrower_palm = self.indices["thrower"].palm_site
        self.palm_grasp = [
            palm_grasp_pose(g, self.grasp_key, thrower_palm, self.object_indices) for g in self.groups
        ]
        """Per group, the object's pose in the catcher's palm frame when held: (offset (3,),
        rotation (3, 3)), the thrower's grasp keyframe mirrored."""
        self.unstable_count = 0
        self.joint_history = JointHistories(lay, n, cfg.average_weight, cfg.average_trend)
        """What the observations keep of earlier steps: frames of q, running averages."""

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        obs = super().reset(seed)
        self.joint_history.reset(obs)
        return obs

    def step(self, actions: dict[str, np.ndarray]):
        out = super().step(actions)
        self.joint_history.fill(out[0], out[4])
        return out

    # ------------------------------------------------------------------ reading the physics

    def gather(self, field: str, cols=None) -> np.ndarray:
        """A bound simulation field (`groups.BIND`) of every env, in env order. Shape: (num_envs, ...).

        Inside `step`, between the physics and the resets, each field is gathered once."""
        return self.groups.gather(field, cols)

    def contact_count(self, sensor: str) -> np.ndarray:
        """Contacts matched by a scene contact sensor (`Scene.*_sensor`). Shape: (num_envs,)."""
        return self.groups.contact_count(sensor)

    @property
    def object_pos(self) -> np.ndarray:
        """Object position, world frame, metres. Shape: (num_envs, 3)."""
        return self.gather("xpos")[:, self.object_indices.body]

    @property
    def object_vel(self) -> np.ndarray:
        """Object linear velocity, world frame, m/s. Shape: (num_envs, 3)."""
        vdr = self.object_indices.qvel
        return self.gather("qvel")[:, vdr : vdr + 3]

    @property
    def object_mat(self) -> np.ndarray:
        """Object orientation (object-to-world). Shape: (num_envs, 3, 3)."""
        return self.gather("xmat")[:, self.object_indices.body].reshape(-1, 3, 3)

    @property
    def camera_pos(self) -> np.ndarray:
        """Head camera position, world frame. Shape: (num_envs, 3)."""
        return self.gather("cam_xpos")[:, self._camera]

    @property
    def camera_mat(self) -> np.ndarray:
        """Head camera orientation (camera-to-world). Shape: (num_envs, 3, 3)."""
        return self.gather("cam_xmat")[:, self._camera].reshape(-1, 3, 3)

    @property
    def thrower_part(self) -> tuple[str, slice]:
        """The agent and the entries of its action that drive the thrower (what pi* regularises)."""
        return "thrower", slice(0, self.layout.action["thrower"].dim)

    def palm_pos(self, agent: str) -> np.ndarray:
        """An agent's palm-site position, world frame. Shape: (num_envs, 3)."""
        return self.gather("site_xpos")[:, self.indices[agent].palm_site]

    def joint_pos(self, agent: str) -> np.ndarray:
        """An agent's 13 observed joint angles, true (no noise), radians. Shape: (num_envs, 13)."""
        return self.gather("qpos")[:, self.indices[agent].qpos]

    def joint_vel(self, agent: str) -> np.ndarray:
        """Their velocities, rad/s. Shape: (num_envs, 13)."""
        return self.gather("qvel")[:, self.indices[agent].qvel]

    # ------------------------------------------------------------------ task hooks

    def _cache(self, on: bool) -> None:
        self.groups.cache(on)

    def _pre_physics_step(self, actions: dict[str, np.ndarray]) -> None:
        self._ctrl = self.actions_to_ctrl(actions)

    def _physics_step(self) -> None:
        self.groups.step(self._ctrl, self.cfg.decimation)

    def _get_dones_and_rewards(self):
        unstable = self.groups.unstable()
        f_geo = self.geometric_features(self)
        features = f_geo if self.feature_source is self.geometric_features else self.feature_source(self)
        self.history = np.concatenate([features[:, None], self.history[:, :-1]], axis=1)
        self.obs_noise.push(self.rng)
        if self.geometric_history is not None:
            self.geometric_history = np.concatenate([f_geo[:, None], self.geometric_history[:, :-1]], axis=1)

        obj_pos = self.object_pos
        catcher_palm, thrower_palm = self.palm_pos("catcher"), self.palm_pos("thrower")
        contact_left = hand_touches(self, "catcher")
        self.hit |= contact_left
        terms = reward_terms(
            self.cfg.reward,
            l_target=np.linalg.norm(obj_pos - self.target, axis=1),
            l_obj=np.linalg.norm(obj_pos - catcher_palm, axis=1),
            l_hand=np.linalg.norm(thrower_palm - catcher_palm, axis=1),
            contact_left=contact_left,
            torque=self.gather("qfrc_actuator")[:, self._robot_dofs],
            qvel=self.gather("qvel")[:, self._robot_dofs],
            env=self,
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
        thrower_contact = hand_touches(self, "thrower")
        info = {
            "reward_terms": {k: np.where(unstable, 0.0, v) for k, v in terms.items()},
            "failures": {k: int(v.sum()) for k, v in failures.items()},
            "failure_masks": failures,
            "unstable": int(unstable.sum()),
            "unstable_mask": unstable,
            "hit": self.hit.copy(),
            "success": success_mask(truncated, contact_left, thrower_contact),
            "contact": {"catcher": contact_left, "thrower": thrower_contact},
            "catch_start": self.catch_start.copy(),
        }
        self.unstable_count += int(unstable.sum())
        return np.where(unstable, 0.0, reward), terminated, truncated, info

    def _state(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Critic state (Eq. 4), parts in `layout.state` order. Shape: (num_envs, state_dim)."""
        return self.layout.state.join(
            {
                "thrower": obs["thrower"],
                "catcher": obs["catcher"],
                "qdot_thrower": self.joint_vel("thrower"),
                "qdot_catcher": self.joint_vel("catcher"),
                "p_obj": self.object_pos,
                "v_obj": self.object_vel,
            }
        )

    def _get_observations(self) -> dict[str, np.ndarray]:
        """Observations (Eq. 2-3), parts in `layout.obs` order, with the episode's bias and noise."""
        own = {
            "thrower": {"f": self.history[:, 0]},
            "catcher": {"tau_f": self.history.reshape(self.num_envs, -1)},
        }
        obs = {
            a: self.layout.obs[a].join(
                {"q": self.joint_pos(a), "p_target": self.target, "arm_cmd": self.arm_command[a]}
                | own[a]
                | self.joint_history.parts(a)
            )
            for a in AGENTS
        }
        return self.obs_noise.apply(obs, self.obs_bias, self.rng)

    def _reset_idx(self, env_ids: np.ndarray) -> None:
        """Reset the given envs: grasp keyframe, joint noise, new target, randomisation, fresh history."""
        cfg, rng = self.cfg, self.rng
        env_ids = np.asarray(env_ids, dtype=np.int64)
        self.target[env_ids] = rng.uniform(cfg.target_low, cfg.target_high, size=(len(env_ids), 3))
        self.catch_start[env_ids] = (
            rng.random(len(env_ids)) < cfg.catch_start_prob if cfg.catch_start_prob else False
        )
        for k, g in enumerate(self.groups):
            local = np.flatnonzero(np.isin(g.env_ids, env_ids))
            if local.size == 0:
                continue
            # One mj_forward per reset: after the keyframe, the parameters and the joint noise.
            g.sim.reset(local, keyframe=self.grasp_key, forward=False)
            g.dr.apply(local, rng, forward=False)
            qpos = g.sim.qpos
            for agent, scale in (("catcher", 1.0), ("thrower", 0.1)):
                adr = self.indices[agent].arm_qpos
                qpos[local[:, None], adr] += (
                    rng.uniform(-1, 1, size=(local.size, adr.size)) * cfg.joint_noise * scale
                )
            g.sim.data("mocap_pos")[local, self._target_mocap] = self.target[g.env_ids[local]]
            g.sim.forward(local)
            caught = local[self.catch_start[g.env_ids[local]]]
            if caught.size:
                place_in_palm(
                    g, caught, self.palm_grasp[k], self.indices["catcher"].palm_site, self.object_indices
                )
        n = len(env_ids)
        noise = cfg.randomization
        for a in AGENTS:
            self.obs_bias[a][env_ids] = (
                rng.normal(0.0, noise.obs_bias_std, (n, self.obs_bias[a].shape[1])) if noise.enabled else 0.0
            )
            self.action_bias[a][env_ids] = (
                rng.normal(0.0, noise.action_bias_std, (n, self.action_bias[a].shape[1]))
                if noise.enabled
                else 0.0
            )
        # Drawn here, applied by the RGB renderer: background pixel noise for this episode.
        self.background_noise[env_ids] = (rng.random(n) < noise.background_prob) if noise.enabled else False
        self.episode_length[env_ids] = 0
        for a in AGENTS:
            self.arm_command[a][env_ids] = 0.0
        self.hit[env_ids] = False
        self.history[env_ids] = self.feature_source(self, env_ids)[:, None, :]
        self.obs_noise.reset(rng, env_ids)
        if self.geometric_history is not None:
            self.geometric_history[env_ids] = self.geometric_features(self, env_ids)[:, None, :]

    # ------------------------------------------------------------------ actions

    def actions_to_ctrl(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        """Controls of normalised actions (Eq. 1), with the action noise, bias and filter applied
        (which draws from the generator and updates the filter state). Shape: (num_envs, nu)."""
        ctrl = np.zeros((self.num_envs, self.scene.model.nu))
        noise = self.cfg.randomization
        unknown = sorted(set(actions) - set(AGENTS))
        if unknown:
            raise KeyError(f"actions must hold exactly the agents {AGENTS}, got unknown {unknown}")
        for agent in AGENTS:
            if agent not in actions:
                raise KeyError(f"actions must hold an entry for every agent {AGENTS}, missing {agent!r}")
            a = np.asarray(actions[agent], dtype=np.float64)
            shape = (self.num_envs, self.layout.action[agent].dim)
            if a.shape != shape:
                raise ValueError(f"actions[{agent!r}] must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"actions[{agent!r}] holds NaN or Inf")
            if noise.enabled and noise.action_noise_std > 0:
                a = a + self.rng.normal(0.0, noise.action_noise_std, a.shape)
            a = np.clip(a + self.action_bias[agent], -1.0, 1.0)
            idx = self.indices[agent]
            w = self.cfg.action_filter[AGENTS.index(agent)]
            self.arm_command[agent] = w * a[:, idx.arm] + (1.0 - w) * self.arm_command[agent]
            a[:, idx.arm] = self.arm_command[agent]
            lo, hi = idx.ctrl_lo, idx.ctrl_hi
            value = np.empty_like(a)
            value[:, idx.arm] = a[:, idx.arm] * hi[idx.arm]
            value[:, idx.hand] = lo[idx.hand] + (a[:, idx.hand] + 1.0) * 0.5 * (hi[idx.hand] - lo[idx.hand])
            ctrl[:, idx.actuators] = value
        return ctrl

    def hold_action(self) -> dict[str, np.ndarray]:
        """Normalised actions that hold the grasp keyframe: arms still, hands at the keyframe targets.

        Per agent, Shape: (num_envs, 13). The "no throw" action.
        """
        key_ctrl = self.scene.model.key_ctrl[self.grasp_key]
        out = {}
        for agent in AGENTS:
            idx = self.indices[agent]
            a = np.zeros(self.layout.action[agent].dim)
            lo, hi = idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]
            a[idx.hand] = 2.0 * (key_ctrl[idx.actuators[idx.hand]] - lo) / (hi - lo) - 1.0
            out[agent] = np.tile(a, (self.num_envs, 1))
        return out

    # ------------------------------------------------------------------ failures, privileged views

    def failure_masks(
        self, obj_pos=None, catcher_palm=None, thrower_palm=None, f_geo=None
    ) -> dict[str, np.ndarray]:
        """The five failure conditions (§III-A.4) at the current state (`envs.terminations`). Each
        Shape: (num_envs,) bool. The arguments, if given, are current values the caller computed."""
        return terminations.failure_masks(self, obj_pos, catcher_palm, thrower_palm, f_geo)

    def privileged_observations(self) -> dict[str, np.ndarray]:
        """The current observations with f (and the catcher's history of it) from the geometric source
        in place of the env's own (`envs.privileged.privileged_observations`)."""
        return privileged.privileged_observations(self)

    # ------------------------------------------------------------------ saving

    def state_dict(self) -> dict:
        """Everything needed to continue exactly where the env is: physics, randomised parameters,
        episode bookkeeping, the generator. Restored by `load_state_dict`."""
        out = super().state_dict()
        out["arrays"] |= {
            k: getattr(self, k).copy()
            for k in ("target", "hit", "history", "background_noise", "catch_start")
        }
        if self.geometric_history is not None:
            out["arrays"]["geometric_history"] = self.geometric_history.copy()
        if self.joint_history.any:
            out["joint_history"] = self.joint_history.state_dict()
        out["feature_noise"] = self.obs_noise.frames.copy()
        return out | {
            "groups": self.groups.state_dict(),
            "obs_bias": {a: v.copy() for a, v in self.obs_bias.items()},
            "action_bias": {a: v.copy() for a, v in self.action_bias.items()},
            "arm_command": {a: v.copy() for a, v in self.arm_command.items()},
            "unstable_count": self.unstable_count,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a `state_dict` taken from an env of the same config."""
        self.groups.load_state_dict(state["groups"])
        super().load_state_dict(state)
        for a in AGENTS:
            self.obs_bias[a][...] = state["obs_bias"][a]
            self.action_bias[a][...] = state["action_bias"][a]
            if "arm_command" in state:
                self.arm_command[a][...] = state["arm_command"][a]
        self.unstable_count = state["unstable_count"]
        if self.joint_history.any:
            self.joint_history.load_state_dict(state["joint_history"])
        if "feature_noise" in state:
            self.obs_noise.frames[...] = state["feature_noise"]

    def close(self) -> None:
        close = getattr(self.feature_source, "close", None)
        if close is not None:
            close()
        self.groups.clear()
