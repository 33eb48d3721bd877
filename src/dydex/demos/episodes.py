"""Cutting a batched, auto-resetting env's stream of steps into finished episodes.

`HandoverEnv` resets finished envs inside `step`, so an episode's last state only survives in
`info["final_state"]`. `EpisodeTracker` keeps one growing buffer per env: before each step the
caller adds that step's frame (whatever it records), after it the tracker reads the object's new
state and the catcher-contact flag, and on `done` it hands back the finished `Episode`.

Per episode of T control steps (60 Hz): frames t = 0 .. T-1 hold what was observed at step t and
the action taken there; `p_obj`, `v_obj` and `hit` hold T + 1 states, the last one the final
state after the last step (world frame, metres, m/s).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dydex.envs.handover import FAILURES, HandoverEnv


@dataclass
class Episode:
    """One finished episode of one env."""

    env: int
    """Index of the env that ran it."""
    object: str
    """Catalogue name of the thrown object."""
    target: np.ndarray
    """p_target, world frame, metres. Shape: (3,)."""
    frames: dict[str, np.ndarray]
    """Per-step records added by the caller, each stacked. Shape: (T, ...)."""
    p_obj: np.ndarray
    """Object position at each step and after the last one, metres. Shape: (T + 1, 3)."""
    v_obj: np.ndarray
    """Object velocity, m/s. Shape: (T + 1, 3)."""
    hit: np.ndarray
    """Whether the catcher's hand had touched the object by each state. Shape: (T + 1,) bool."""
    p_hand: np.ndarray
    """Thrower palm position at each state, metres. Shape: (T + 1, 3)."""
    success: bool
    """Caught and held at the time-out (the env's success flag)."""
    failure: str
    """The failure that ended it ("" for a time-out)."""
    extras: dict = field(default_factory=dict)
    """Anything the caller attaches (e.g. the scripted thrower's plan summary)."""

    @property
    def length(self) -> int:
        return len(self.p_obj) - 1

    @property
    def outcome(self) -> str:
        """ "success", "hit" (touched, not held), "miss" (time-out untouched) or the failure name."""
        if self.success:
            return "success"
        if self.failure:
            return self.failure
        return "hit" if self.hit[-1] else "miss"


class EpisodeTracker:
    """Per-env episode buffers over a batched env.

    Usage per control step: `add_frame({...})` with (num_envs, ...) arrays, then `env.step`, then
    `after_step(info)`, which returns the episodes that just finished.
    """

    def __init__(self, env: HandoverEnv) -> None:
        self.env = env
        self._names = [o.name for o in env.objects]
        # Where the object's position and velocity lie in the env's critic state (`env.layout`).
        self._p_obj, self._v_obj = env.layout.state["p_obj"], env.layout.state["v_obj"]
        self._buffers: list[dict[str, list]] = [self._fresh(i) for i in range(env.num_envs)]

    def _fresh(self, i: int) -> dict[str, list]:
        env = self.env
        state = env.state()[i]
        return {
            "frames": [],
            "p_obj": [state[self._p_obj].copy()],
            "v_obj": [state[self._v_obj].copy()],
            "hit": [bool(env.hit[i])],
            "p_hand": [env.palm_pos("thrower")[i].copy()],
            "target": env.target[i].copy(),
        }

    def restart(self) -> None:
        """Drop partial episodes (after an explicit `env.reset`)."""
        self._buffers = [self._fresh(i) for i in range(self.env.num_envs)]

    def add_frame(self, frame: dict[str, np.ndarray]) -> None:
        """Record this step's frame for every env. Each value Shape: (num_envs, ...)."""
        for i, buf in enumerate(self._buffers):
            buf["frames"].append({k: np.asarray(v[i]).copy() for k, v in frame.items()})

    def after_step(self, info: dict) -> list[Episode]:
        """Read the post-step state; return the episodes that ended with this step."""
        env = self.env
        done = info["done"]
        state = env.state()
        palm = env.palm_pos("thrower")
        final_state = info.get("final_state")
        finished = []
        for i, buf in enumerate(self._buffers):
            if done[i]:
                s = final_state[i]
                buf["p_obj"].append(s[self._p_obj].copy())
                buf["v_obj"].append(s[self._v_obj].copy())
                # The env resets the thrower's palm too; the final palm pose is not kept by the
                # env, the last pre-reset one stands in for it.
                buf["p_hand"].append(buf["p_hand"][-1])
            else:
                buf["p_obj"].append(state[i, self._p_obj].copy())
                buf["v_obj"].append(state[i, self._v_obj].copy())
                buf["p_hand"].append(palm[i].copy())
            buf["hit"].append(bool(info["hit"][i]))
            if done[i]:
                finished.append(self._finish(i, buf, info))
                self._buffers[i] = self._fresh(i)
        return finished

    def _finish(self, i: int, buf: dict, info: dict) -> Episode:
        frames = buf["frames"]
        stacked = {k: np.stack([f[k] for f in frames]) for k in frames[0]} if frames else {}
        failure = ""
        for name in FAILURES:
            if info["failure_masks"][name][i]:
                failure = name
                break
        if not failure and info["episode_length"][i] < self.env.max_episode_length:
            failure = "unstable"  # terminated with no failure flag: the simulation diverged
        return Episode(
            env=i,
            object=self._names[self.env.object_index[i]],
            target=buf["target"],
            frames=stacked,
            p_obj=np.array(buf["p_obj"]),
            v_obj=np.array(buf["v_obj"]),
            hit=np.array(buf["hit"]),
            p_hand=np.array(buf["p_hand"]),
            success=bool(info["success"][i]),
            failure=failure,
        )
