"""Rehearsing a planned throw in a private copy of one env's simulation (the thrower's forward model).

A `Rehearsal` copies one env's model (with its per-env parameters) and full integration state into
scratch MuJoCo structures, drives them with exactly the controls the env would apply for the
thrower's plan (the catcher holding still), and reports where the rehearsed flight passes closest
to the target. The batched simulation is never touched. With randomisation off and the same
controls, the env then reproduces the rehearsal; the env's per-step action noise, when on, is not
rehearsed.

The flight is measured as it was aimed: the object's path after release up to its first contact
with the catcher, then the free flight extrapolated from there (MuJoCo's integrator, no drag), so
that the catcher's hand, lying just under p_target, does not hide where the throw was going.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from dydex.assets.scene import Scene
from dydex.demos.trajectory import closest_approach, free_flight_closest_approach
from dydex.sim.contacts import contact_sensor_layout

if TYPE_CHECKING:
    from dydex.demos.kinematics import HandPointKinematics
    from dydex.demos.scripted import ScriptedThrower
    from dydex.envs.handover import HandoverEnv

EXTRAPOLATION_S = 0.6
"""Seconds of free flight extrapolated after the object first touches the catcher."""
MARGIN_STEPS = 8
"""Control steps simulated beyond the planned arrival."""


class Rehearsal:
    """Scratch simulation of the envs of one object group.

    Args:
        env: the batched env.
        group: one of `env.groups` (its `sim` and `env_ids`).
    """

    def __init__(self, env: HandoverEnv, group) -> None:
        self.env = env
        self.group = group
        self._model: mujoco.MjModel | None = None
        self._data: mujoco.MjData | None = None
        self._obj_qpos = env.object_indices.qpos
        self._obj_qvel = env.object_indices.qvel
        layout = contact_sensor_layout(group.sim.model, Scene.arm_object_sensor("catcher"))
        self._catcher_found = int(layout.field_index("found")[0, 0])
        self._ctrl_maps = {a: env.indices[a] for a in ("thrower", "catcher")}
        self._catcher_ctrl = self._to_ctrl("catcher", env.hold_action()["catcher"][0])

    def _to_ctrl(self, agent: str, action: np.ndarray) -> np.ndarray:
        """Actuator values of one agent's normalised action, as `HandoverEnv` maps them (Eq. 1)."""
        idx = self._ctrl_maps[agent]
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        lo, hi = idx.ctrl_lo, idx.ctrl_hi
        value = np.empty_like(a)
        value[idx.arm] = a[idx.arm] * hi[idx.arm]
        value[idx.hand] = lo[idx.hand] + (a[idx.hand] + 1.0) * 0.5 * (hi[idx.hand] - lo[idx.hand])
        return value

    def run(self, thrower: ScriptedThrower, e: int, i: int, kin: HandPointKinematics) -> np.ndarray:
        """Rehearse env `e` (row `i` of this group) under `thrower`'s current plan for it.

        Returns the point of the rehearsed flight closest to p_target, world frame, metres. Shape: (3,).
        """
        env, sim = self.env, self.group.sim
        self._model = sim.get_model(i, self._model)
        self._data = sim.get_data(i, forward=False, out=self._data)
        model, data = self._model, self._data
        thrower_act = self._ctrl_maps["thrower"].actuators
        data.ctrl[self._ctrl_maps["catcher"].actuators] = self._catcher_ctrl
        target = env.target[e]
        k0 = int(env.episode_length[e])
        k_release = int(thrower.release_step[e])
        k_end = min(
            k_release + int(np.ceil(thrower.flight_time[e] / thrower.dt)) + MARGIN_STEPS,
            env.max_episode_length,
        )
        rows = np.array([e])
        path, vel, touch = [], [], []
        for k in range(k0, k_end):
            if k == k_release - 1 and thrower.cfg.aim_at_release:
                thrower.aim_release(e, kin, data.qpos.copy())
            step = np.array([k])
            action = thrower.perturb(
                rows, step, thrower.command(rows, step, data.qpos[thrower.arm_qpos][None])
            )[0]
            data.ctrl[thrower_act] = self._to_ctrl("thrower", action)
            for _ in range(env.cfg.decimation):
                mujoco.mj_step(model, data)
            if k + 1 >= k_release:
                path.append(data.qpos[self._obj_qpos : self._obj_qpos + 3].copy())
                vel.append(data.qvel[self._obj_qvel : self._obj_qvel + 3].copy())
                touch.append(data.sensordata[self._catcher_found] > 0)
        if not path:
            return data.qpos[self._obj_qpos : self._obj_qpos + 3].copy()
        path_arr = np.array(path)
        first = int(np.argmax(touch)) if any(touch) else len(path)
        free = path_arr[: max(first, 1)]
        dist, _, point = closest_approach(free[:, None], target[None])
        if first < len(path) and first > 0:
            steps = int(EXTRAPOLATION_S / model.opt.timestep)
            d2, _, p2 = free_flight_closest_approach(
                path_arr[first - 1][None], vel[first - 1][None], target[None], model.opt.timestep, steps
            )
            if d2[0] < dist[0]:
                return p2[0]
        return point[0]
