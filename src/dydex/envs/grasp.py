"""The object held in a palm: its pose at the grasp keyframe and, for the catch-start curriculum
(`EnvConfig.catch_start_prob`), placing it at rest in the catcher's palm.

Palm frame (the palm site's): x the palm normal, y across the palm (the thumb's side), z toward
the wrist. The catcher's hand mirrors the thrower's across the palm's lateral (y) axis.
"""

from __future__ import annotations

import mujoco
import numpy as np

from dydex.envs.groups import ObjectGroup, ObjectIndices


def palm_grasp_pose(
    g: ObjectGroup, grasp_key: int, palm_site: int, obj: ObjectIndices
) -> tuple[np.ndarray, np.ndarray]:
    """The object's pose in the thrower's palm-site frame at the grasp keyframe, mirrored across
    the palm's lateral axis for the catcher: (offset (3,) metres, rotation (3, 3)), palm frame."""
    data = g.sim.get_data(0)
    mujoco.mj_resetDataKeyframe(g.sim.model, data, grasp_key)
    mujoco.mj_forward(g.sim.model, data)
    rot = data.site_xmat[palm_site].reshape(3, 3)
    offset = rot.T @ (data.xpos[obj.body] - data.site_xpos[palm_site])
    offset[1] = -offset[1]  # the palm's y axis is lateral (thumb side): mirrored for the other hand
    return offset, rot.T @ data.xmat[obj.body].reshape(3, 3)


def place_in_palm(
    g: ObjectGroup,
    local: np.ndarray,
    grasp: tuple[np.ndarray, np.ndarray],
    palm_site: int,
    obj: ObjectIndices,
) -> None:
    """Move the object of the group's rows `local` to `grasp` (offset, rotation) in the frame of
    `palm_site`, at rest, and recompute their derived fields."""
    offset, rel = grasp
    model = g.sim.model
    pos = g.sim.data("site_xpos")[local, palm_site]
    # site_xmat is not bound (not read per step): the palm body's frame times the site's own.
    local_rot = np.empty(9)
    mujoco.mju_quat2Mat(local_rot, model.site_quat[palm_site])
    body_rot = g.sim.data("xmat")[local, model.site_bodyid[palm_site]].reshape(-1, 3, 3)
    rot = body_rot @ local_rot.reshape(3, 3)
    qpos, qvel = g.sim.qpos, g.sim.qvel
    adr, vdr = obj.qpos, obj.qvel
    for j, e in enumerate(local):
        qpos[e, adr : adr + 3] = pos[j] + rot[j] @ offset
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, (rot[j] @ rel).reshape(-1))
        qpos[e, adr + 3 : adr + 7] = quat
        qvel[e, vdr : vdr + 6] = 0.0
    g.sim.forward(local)
