"""Self-collision and torso clearance on a kinematic copy of the robot (no dynamics, no object).

The exported `robot.mjb` is loaded once; each check writes joint angles into its own `MjData`,
runs `mj_kinematics` and `mj_collision`, and keeps the robot-robot pairs only (torso, head, both
arms and hands; the object, floor and backdrop are left out). Robot geoms get a margin of
`detect`, so pairs closer than that are reported with their signed distance (negative:
penetrating). Joints the runtime does not observe (the hands' passive, linkage-coupled joints)
keep the grasp keyframe's angles.
"""

from __future__ import annotations

import mujoco
import numpy as np

from dydex.deploy.manifest import Manifest


class KinematicRobot:
    """The robot's kinematic copy and its robot-robot distances.

    Args:
        manifest: the export's manifest (robot model, bodies, joint names).
        detect: margin (m) within which pairs are reported.
    """

    def __init__(self, manifest: Manifest, detect: float = 0.05) -> None:
        robot = manifest.data["robot"]
        self.model = mujoco.MjModel.from_binary_path(str(manifest.file(robot)))
        self.data = mujoco.MjData(self.model)
        m = self.model
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "grasp")
        if key >= 0:
            mujoco.mj_resetDataKeyframe(m, self.data, key)
        self.agents = manifest.agents
        self.qpos = {
            a: m.jnt_qposadr[[m.joint(j).id for j in manifest.agent(a)["joints"]]] for a in self.agents
        }
        # Owner of each geom: an agent's index, len(agents) for the static robot bodies, -1 otherwise.
        owner = np.full(m.ngeom, -1, dtype=np.int64)
        static = len(self.agents)
        for k, a in enumerate(self.agents):
            for body in robot["bodies"][a]:
                owner[m.geom_bodyid == m.body(body).id] = k
        for body in robot["static_bodies"]:
            owner[m.geom_bodyid == m.body(body).id] = static
        self.owner = owner
        robot_geoms = owner >= 0
        m.geom_margin[robot_geoms] = detect
        m.geom_gap[robot_geoms] = 0.0
        # Only robot geoms collide in the copy: the object and world geoms are switched off.
        m.geom_contype[~robot_geoms] = 0
        m.geom_conaffinity[~robot_geoms] = 0

    def distances(self, q: dict[str, np.ndarray]) -> np.ndarray:
        """Per agent, the smallest signed distance (m) of its arm and hand to any other robot geom
        (the torso, the head, the other side, or its own non-adjacent links), +inf if none is
        within the detection margin.

        Args:
            q: per agent, its observed joint angles (rad). Shape: (num_joints,).
        Returns:
            Shape: (num_agents,).
        """
        d = self.data
        for a in self.agents:
            d.qpos[self.qpos[a]] = q[a]
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        out = np.full(len(self.agents), np.inf)
        if d.ncon == 0:
            return out
        con = d.contact[: d.ncon]
        g1, g2, dist = con.geom[:, 0], con.geom[:, 1], con.dist
        o1, o2 = self.owner[g1], self.owner[g2]
        for k in range(len(self.agents)):
            mine = ((o1 == k) & (o2 >= 0)) | ((o2 == k) & (o1 >= 0))
            if mine.any():
                out[k] = float(dist[mine].min())
        return out
