"""The privileged state: the true simulation state that experts act on (never a policy's input).

Experts (`dydex.experts`) are baselines and teachers; they read the object's true pose and
velocity, contacts and the arms' measured joint motion. Learned policies see only their
observations (Eq. 2-3); a critic sees `HandoverEnv.state()` (Eq. 4).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dydex.envs.terminations import hand_touches

if TYPE_CHECKING:
    from dydex.envs.handover import HandoverEnv


@dataclass
class PrivilegedState:
    """True state of every env at the start of a control step. Every array is `(num_envs, ...)`,
    world frame, metres, radians, seconds."""

    q: dict[str, np.ndarray]
    """Per agent, the 7 arm and 6 actuated hand joint angles (no noise). Shape: (n, 13)."""
    qdot: dict[str, np.ndarray]
    """Per agent, their velocities, rad/s. Shape: (n, 13)."""
    p_obj: np.ndarray
    """Object centre. Shape: (n, 3)."""
    v_obj: np.ndarray
    """Object centre's linear velocity, m/s. Shape: (n, 3)."""
    R_obj: np.ndarray
    """Object orientation, object-to-world. Shape: (n, 3, 3)."""
    w_obj: np.ndarray
    """Object angular velocity, world frame, rad/s. Shape: (n, 3)."""
    contact: dict[str, np.ndarray]
    """Per agent, whether its hand touches the object. Shape: (n,) bool."""
    palm_pos: dict[str, np.ndarray]
    """Per agent, the palm site's position. Shape: (n, 3)."""
    target: np.ndarray
    """p_target. Shape: (n, 3)."""
    episode_step: np.ndarray
    """Control steps since the episode started. Shape: (n,) int."""
    object_index: np.ndarray
    """Index into `HandoverEnv.objects` of each env's object. Shape: (n,) int."""

    @classmethod
    def from_env(cls, env: HandoverEnv) -> PrivilegedState:
        agents = env.possible_agents
        R = env.object_mat.copy()
        vdr = env.object_indices.qvel
        w_local = env.gather("qvel")[:, vdr + 3 : vdr + 6]  # a free joint's angular velocity: body frame
        return cls(
            q={a: env.joint_pos(a).copy() for a in agents},
            qdot={a: env.joint_vel(a).copy() for a in agents},
            p_obj=env.object_pos.copy(),
            v_obj=env.object_vel.copy(),
            R_obj=R,
            w_obj=np.einsum("nij,nj->ni", R, w_local),
            contact={a: hand_touches(env, a) for a in agents},
            palm_pos={a: env.palm_pos(a).copy() for a in agents},
            target=env.target.copy(),
            episode_step=env.episode_length.copy(),
            object_index=env.object_index.copy(),
        )


def privileged_observations(env: HandoverEnv) -> dict[str, np.ndarray]:
    """The current observations of a `HandoverEnv` with f (and the catcher's history of it) from the
    geometric source, unrendered and exact, in place of the env's own source: what a teacher trained
    on geometric features acts on while a student learns from the rendered ones. The same noise and
    bias as the observations. Per agent, Shape: (num_envs, obs_dim)."""
    obs = env.last_obs
    if obs is None:
        raise RuntimeError("HandoverEnv.privileged_observations() needs reset() first")
    out = {a: o.copy() for a, o in obs.items()}
    if env.geometric_history is None:
        return out
    n = env.num_envs
    own = {"thrower": env.history[:, 0], "catcher": env.history.reshape(n, -1)}
    geo = {"thrower": env.geometric_history[:, 0], "catcher": env.geometric_history.reshape(n, -1)}
    for a in own:
        out[a][:, env.layout.features(a)] += geo[a] - own[a]
    return out
