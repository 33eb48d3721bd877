"""Domain randomisation of one object's batch of envs (paper Table "Randomization Parameters").

Physical terms are written into the batch's per-env model parameters (`BatchedSim.expand`) at
reset; observation and action noise live in the env. Every draw comes from the generator passed
in (the env's seeded one).

Mass: a catalogue object's mass is drawn from `object_mass_range` (the paper's U(0.3, 0.5) kg, in
place of its catalogue mass); a user object's (split "user") is its own mass times a factor drawn
from `user_mass_scale_range`, so that the mass its file states is the centre of the draws.

Restitution: MuJoCo has no coefficient of restitution; a contact is a spring-damper whose damping
ratio sets how much of the approach speed survives the impact. The object's geom carries the
contact parameters (its `solmix` dominates every contact it makes), and the sampled restitution
e = e0 + U(-0.04, 0.04) becomes its damping ratio through `restitution_to_dampratio`.
"""

from __future__ import annotations

import numpy as np

from dydex.assets.scene import Scene, restitution_to_dampratio
from dydex.envs.config import RandomizationConfig
from dydex.sim.batched import BatchedSim


class DomainRandomizer:
    """Samples and writes the physical randomisation terms for some envs of one batch."""

    def __init__(self, cfg: RandomizationConfig, sim: BatchedSim, scene: Scene) -> None:
        self.cfg = cfg
        self.sim = sim
        model = scene.model
        self._obj_body = model.body(scene.object_body).id
        self._obj_geom = model.geom(scene.object_geom).id
        hand_bodies = {model.body(b).id for side in scene.robot.sides.values() for b in side.hand_bodies}
        self._friction_geoms = np.array(
            [self._obj_geom] + [g for g in range(model.ngeom) if model.geom_bodyid[g] in hand_bodies]
        )
        sides = scene.robot.sides.values()
        self._pos_act = np.array([model.actuator(a).id for s in sides for a in s.hand_actuators])
        self._vel_act = np.array([model.actuator(a).id for s in sides for a in s.arm_actuators])
        robot_joints = [model.joint(j).id for s in sides for j in s.arm_joints + s.hand_joints]
        self._robot_dofs = model.jnt_dofadr[robot_joints]
        # Nominal values, copied before anything is expanded.
        self._mass0 = float(model.body_mass[self._obj_body])
        self._user_object = scene.obj.split == "user"
        self._inertia0 = model.body_inertia[self._obj_body].copy()
        self._gain0 = model.actuator_gainprm.copy()
        self._bias0 = model.actuator_biasprm.copy()
        self._damping0 = model.dof_damping.copy()
        self._friction0 = model.geom_friction[self._friction_geoms, 0].copy()
        self._solref0 = model.geom_solref[self._obj_geom].copy()

    def apply(
        self, env_ids: np.ndarray, rng: np.random.Generator, forward: bool = True
    ) -> dict[str, np.ndarray]:
        """Sample new parameters for `env_ids` (indices into this batch) and write them.

        `forward=False`: the caller runs mj_forward on these envs afterwards.

        Returns the sampled values by term, each Shape: (len(env_ids), ...), for logging and tests.
        """
        cfg, sim, n = self.cfg, self.sim, len(env_ids)
        drawn: dict[str, np.ndarray] = {}
        if n == 0:
            return drawn
        setconst = False
        if cfg.on("object_mass"):
            if self._user_object:
                mass = self._mass0 * rng.uniform(*cfg.user_mass_scale_range, size=n)
            else:
                mass = rng.uniform(*cfg.object_mass_range, size=n)
            sim.expand("body_mass")[env_ids, self._obj_body] = mass
            sim.expand("body_inertia")[env_ids, self._obj_body] = (
                self._inertia0 * (mass / self._mass0)[:, None]
            )
            drawn["object_mass"] = mass
            setconst = True
        if cfg.on("object_color"):
            rgb = rng.uniform(0.0, 1.0, size=(n, 3))
            sim.expand("geom_rgba")[env_ids, self._obj_geom, :3] = rgb
            drawn["object_color"] = rgb
        if cfg.on("joint_stiffness") or cfg.on("joint_damping"):
            gain = sim.expand("actuator_gainprm")
            bias = sim.expand("actuator_biasprm")
            gain[env_ids] = self._gain0
            bias[env_ids] = self._bias0
            if cfg.on("joint_stiffness"):
                k = rng.uniform(*cfg.joint_stiffness_range, size=(n, 1))
                # Position servo: force = kp (ctrl - q) - kv qdot -> gainprm[0] = kp, biasprm[1] = -kp.
                gain[env_ids[:, None], self._pos_act, 0] = self._gain0[self._pos_act, 0] * k
                bias[env_ids[:, None], self._pos_act, 1] = self._bias0[self._pos_act, 1] * k
                drawn["joint_stiffness"] = k[:, 0]
            if cfg.on("joint_damping"):
                c = rng.uniform(*cfg.joint_damping_range, size=(n, 1))
                # Velocity servo: force = kv (ctrl - qdot) -> gainprm[0] = kv, biasprm[2] = -kv;
                # the position servos' damping term biasprm[2] and passive joint damping scale too.
                gain[env_ids[:, None], self._vel_act, 0] = self._gain0[self._vel_act, 0] * c
                acts = np.concatenate([self._vel_act, self._pos_act])
                bias[env_ids[:, None], acts, 2] = self._bias0[acts, 2] * c
                damping = sim.expand("dof_damping")
                damping[env_ids] = self._damping0
                damping[env_ids[:, None], self._robot_dofs] = self._damping0[self._robot_dofs] * c
                drawn["joint_damping"] = c[:, 0]
        if cfg.on("restitution"):
            e = cfg.restitution_base + rng.uniform(*cfg.restitution_range, size=n)
            solref = sim.expand("geom_solref")
            solref[env_ids, self._obj_geom, 0] = self._solref0[0]
            solref[env_ids, self._obj_geom, 1] = restitution_to_dampratio(e)
            drawn["restitution"] = e
        if cfg.on("friction"):
            offset = rng.uniform(*cfg.friction_range, size=(n, 1))
            friction = sim.expand("geom_friction")
            friction[env_ids[:, None], self._friction_geoms, 0] = np.maximum(self._friction0 + offset, 0.0)
            drawn["friction"] = offset[:, 0]
        if setconst:
            sim.set_const(env_ids, forward=forward)
        return drawn
