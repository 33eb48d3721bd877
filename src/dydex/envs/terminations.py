"""Failure conditions of the handover task (paper §III-A.4), each a named pure function.

All inputs are batched, world frame, metres; each condition returns Shape: (num_envs,) bool. An
episode ends (terminated) when any one holds; `HandoverEnv.failure_masks` evaluates them all.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dydex.assets.scene import Scene
from dydex.envs.features import object_visible


def object_fell(obj_pos: np.ndarray, min_height: float) -> np.ndarray:
    """The object is below `min_height` (z < 0.1 m by default). obj_pos Shape: (num_envs, 3)."""
    return obj_pos[:, 2] < min_height


def catcher_off_target(catcher_palm: np.ndarray, target: np.ndarray, max_distance: float) -> np.ndarray:
    """The catcher's palm is farther than `max_distance` (0.4 m) from p_target."""
    return np.linalg.norm(catcher_palm - target, axis=1) > max_distance


def palms_too_close(thrower_palm: np.ndarray, catcher_palm: np.ndarray, min_distance: float) -> np.ndarray:
    """The palms are closer than `min_distance` (0.1 m)."""
    return np.linalg.norm(thrower_palm - catcher_palm, axis=1) < min_distance


def unintended_contact(arm_any: np.ndarray, arm_object: np.ndarray) -> np.ndarray:
    """One agent's arm touches something other than the object (the environment, the other arm,
    itself): more contacts of any kind than with the object. Contact counts, each Shape: (num_envs,)."""
    return arm_any > arm_object


def out_of_view(visible: np.ndarray) -> np.ndarray:
    """The head camera does not see the object."""
    return ~np.asarray(visible, dtype=bool)


def hand_touches(env: Any, agent: str) -> np.ndarray:
    """Whether an agent's hand touches the object: a MuJoCo contact between them, or a distance
    below `SceneConfig.touch_tolerance` (an object at rest in the hand loses MuJoCo contact for
    single steps at a fraction of a millimetre). Shape: (num_envs,) bool."""
    touching = env.contact_count(Scene.hand_object_sensor(agent)) > 0
    sensors = env.scene.hand_distance_sensors(agent)
    if sensors:
        touching |= env.groups.sensor_min(sensors) < env.scene.config.touch_tolerance
    return touching


def success_mask(
    truncated: np.ndarray, catcher_contact: np.ndarray, thrower_contact: np.ndarray
) -> np.ndarray:
    """Success (paper §IV): the episode reached its time-out with no failure and, at that last step,
    the catcher's hand holds the object and the thrower's does not. Each Shape: (num_envs,) bool."""
    return (
        np.asarray(truncated, bool) & np.asarray(catcher_contact, bool) & ~np.asarray(thrower_contact, bool)
    )


def failure_masks(
    env: Any, obj_pos=None, catcher_palm=None, thrower_palm=None, f_geo=None
) -> dict[str, np.ndarray]:
    """Every failure condition of a `HandoverEnv` at its current state, by name (the env's FAILURES
    order). Arguments left None are read from the env (its public accessors)."""
    cfg = env.cfg
    obj_pos = env.object_pos if obj_pos is None else obj_pos
    catcher_palm = env.palm_pos("catcher") if catcher_palm is None else catcher_palm
    thrower_palm = env.palm_pos("thrower") if thrower_palm is None else thrower_palm
    f_geo = env.geometric_features(env) if f_geo is None else f_geo
    visible = getattr(env.feature_source, "visible", None)
    unintended = np.zeros(env.num_envs, dtype=bool)
    for agent in env.possible_agents:
        any_ = env.contact_count(Scene.arm_any_sensor(agent))
        unintended |= unintended_contact(any_, env.contact_count(Scene.arm_object_sensor(agent)))
    return {
        "object_fell": object_fell(obj_pos, cfg.min_object_height),
        "catcher_off_target": catcher_off_target(catcher_palm, env.target, cfg.max_target_distance),
        "palms_too_close": palms_too_close(thrower_palm, catcher_palm, cfg.min_palm_distance),
        "unintended_contact": unintended,
        # In rgb mode the segmentation mask of the rendered frame says whether the object is seen.
        "out_of_view": out_of_view(object_visible(f_geo) if visible is None else visible),
    }
