"""The env's physics: one simulation per object, and the model addresses the task reads, resolved once.

Each object has its own compiled scene and simulation backend (`dydex.sim.backend`); env i
simulates object i mod K. `ObjectGroups` hides that split: fields and contact sensors are
gathered in global env order, physics steps loop over the K groups (K <= 18), never over envs.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from dydex.assets.objects import ObjectSpec
from dydex.assets.scene import Scene, build_scene
from dydex.envs.config import RandomizationConfig
from dydex.envs.layout import Layout
from dydex.envs.randomization import DomainRandomizer
from dydex.sim.backend import SimBackend, make_backend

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

# Fields read every step: bound at construction (a field bound later reads zeros until a call).
BIND = (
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


@dataclass
class ObjectGroup:
    """The envs simulating one object."""

    scene: Scene
    """The compiled scene of this object (robot, object, target marker)."""
    sim: SimBackend
    """Their simulations, one row per env of the group."""
    env_ids: np.ndarray
    """Global env indices of the rows. Shape: (n,) int."""
    dr: DomainRandomizer
    """Their domain randomiser."""


class AgentIndices:
    """Model addresses of one agent, resolved once (identical across the objects' scenes).

    Attributes: qpos / qvel (13 observed joints' addresses), actuators (13, action order), arm and
    hand (positions of the arm and hand entries in the agent's action), ctrl_lo / ctrl_hi (the
    actuators' control ranges), palm_site (site id), arm_qpos (the 7 arm joints' qpos addresses).
    """

    def __init__(self, model: mujoco.MjModel, scene: Scene, agent: str, action: Layout) -> None:
        side = scene.robot.agent(agent)
        joints = [model.joint(j).id for j in side.joints]
        self.qpos = model.jnt_qposadr[joints]
        self.qvel = model.jnt_dofadr[joints]
        self.actuators = np.array([model.actuator(a).id for a in side.actuators])
        lo, hi = model.actuator_ctrlrange[self.actuators].T
        self.arm = np.arange(action.dim)[action["arm"]]
        self.hand = np.arange(action.dim)[action["hand"]]
        self.ctrl_lo, self.ctrl_hi = lo, hi
        self.palm_site = model.site(side.palm_site).id
        self.arm_qpos = model.jnt_qposadr[[model.joint(j).id for j in side.arm_joints]]


@dataclass(frozen=True)
class ObjectIndices:
    """Model addresses of the thrown object (identical across the objects' scenes)."""

    body: int
    """Body id."""
    joint: int
    """Free joint id."""
    qpos: int
    """First qpos address of the free joint: position (3), then quaternion (4)."""
    qvel: int
    """First dof address: linear velocity (3, world), then angular (3, local)."""

    @classmethod
    def of(cls, model: mujoco.MjModel, scene: Scene) -> ObjectIndices:
        joint = model.joint(scene.object_joint).id
        return cls(
            body=model.body(scene.object_body).id,
            joint=joint,
            qpos=int(model.jnt_qposadr[joint]),
            qvel=int(model.jnt_dofadr[joint]),
        )


class ObjectGroups(Sequence[ObjectGroup]):
    """The object groups of an env, with fields gathered in global env order.

    Args:
        objects: the env's objects; env i gets object i mod len(objects).
        num_envs: number of envs.
        num_threads: simulation threads per group (0: one per CPU).
        backend: the simulation backend's registered name (`dydex.sim.backend`).
        randomization: the domain randomisation config.
    """

    def __init__(
        self,
        objects: Sequence[ObjectSpec],
        num_envs: int,
        num_threads: int,
        backend: str,
        randomization: RandomizationConfig,
    ) -> None:
        self.num_envs = int(num_envs)
        self.object_index = np.arange(self.num_envs) % len(objects)
        self._groups: list[ObjectGroup] = []
        for k, obj in enumerate(objects):
            ids = np.flatnonzero(self.object_index == k)
            if ids.size == 0:
                continue
            scene = build_scene(obj)
            sim = make_backend(backend, scene.model, len(ids), num_threads, bind=BIND)
            self._groups.append(ObjectGroup(scene, sim, ids, DomainRandomizer(randomization, sim, scene)))
        self._where = np.empty((self.num_envs, 2), dtype=np.int64)
        for k, g in enumerate(self._groups):
            self._where[g.env_ids] = np.stack([np.full(len(g.env_ids), k), np.arange(len(g.env_ids))], 1)
        self._cache: dict[str, np.ndarray] | None = None
        self._sensor_adr: dict[tuple[int, tuple[str, ...]], list[int]] = {}

    def __getitem__(self, k):  # type: ignore[override]
        return self._groups[k]

    def __len__(self) -> int:
        return len(self._groups)

    def __iter__(self) -> Iterator[ObjectGroup]:
        return iter(self._groups)

    def locate(self, env_id: int) -> tuple[ObjectGroup, int]:
        """The group simulating env `env_id` and the env's row in it."""
        k, local = self._where[int(env_id)]
        return self._groups[int(k)], int(local)

    # ------------------------------------------------------------------ gathering

    def cache(self, on: bool) -> None:
        """Between `cache(True)` and `cache(False)` each field is gathered once (the state is fixed)."""
        self._cache = {} if on else None

    def gather(self, field: str, cols=None) -> np.ndarray:
        """A bound sim field for all envs in global order. Shape: (num_envs, ...)."""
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

    def contact_count(self, sensor: str) -> np.ndarray:
        """Contacts matched by contact sensor `sensor` (`Scene.*_sensor` names). Shape: (num_envs,)."""
        out = np.empty(self.num_envs)
        for g in self._groups:
            out[g.env_ids] = g.sim.contact_count(sensor)
        return out

    def sensor_min(self, sensors: tuple[str, ...]) -> np.ndarray:
        """The smallest reading of the scalar sensors `sensors`, per env. Shape: (num_envs,)."""
        out = np.empty(self.num_envs)
        for k, g in enumerate(self._groups):
            adr = self._sensor_adr.get((k, sensors))
            if adr is None:
                adr = self._sensor_adr[k, sensors] = [int(g.scene.model.sensor(n).adr[0]) for n in sensors]
            out[g.env_ids] = g.sim.data("sensordata")[:, adr].min(axis=1)
        return out

    # ------------------------------------------------------------------ physics

    def step(self, ctrl: np.ndarray, nstep: int) -> None:
        """Hold `ctrl` (num_envs, nu) for `nstep` physics steps in every group."""
        for g in self._groups:
            g.sim.step(ctrl[g.env_ids], nstep=nstep)

    def unstable(self) -> np.ndarray:
        """Envs whose simulation diverged or failed since their reset. Shape: (num_envs,) bool."""
        out = np.zeros(self.num_envs, dtype=bool)
        for g in self._groups:
            out[g.env_ids] = g.sim.unstable()
        return out

    def state_dict(self) -> list[dict]:
        """Per group, the physics state and the randomised parameters."""
        out = []
        for g in self._groups:
            params = {}
            for name in RANDOMIZED_FIELDS:
                values = g.sim.expanded(name)
                if values is not None:
                    params[name] = np.array(values)
            out.append({"state": g.sim.get_state(), "params": params})
        return out

    def load_state_dict(self, saved: list[dict]) -> None:
        if len(saved) != len(self._groups):
            raise ValueError(
                f"state_dict holds {len(saved)} object groups, this env has {len(self._groups)}: "
                "it was saved from an env with other objects or num_envs"
            )
        for g, s in zip(self._groups, saved, strict=True):
            for name, values in s["params"].items():
                g.sim.expand(name)[...] = values
            if s["params"]:
                g.sim.set_const()
            g.sim.set_state(s["state"])

    def clear(self) -> None:
        self._groups.clear()
