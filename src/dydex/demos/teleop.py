"""Teleoperating the thrower: a device protocol, a keyboard device, a scripted device.

The paper collects its demonstrations by teleoperating the right arm in simulation (§III-B). A
`TeleopDevice` turns a person's input into a `TeleopCommand` once per control step: 7 normalised
arm joint velocities (the action's first 7 entries, Eq. 1) and a grip level between open (0) and
the grasp (1). A gamepad, a SpaceMouse or a hand tracker plugs in by implementing `reset` and
`poll`. `KeyboardDevice` reads keys through MuJoCo's interactive viewer (`mujoco.viewer`, needs a
screen); `ScriptedDevice` replays commands, for tests and headless checks.

Keyboard (the viewer's own shortcuts stay active; these keys do not collide with the ones used most):
    LEFT / RIGHT   select the previous / next arm joint (shoulder pitch, roll, yaw, elbow, wrist
                   yaw, pitch, roll)
    UP / DOWN      raise / lower the selected joint's velocity by `step` (hold for key repeat)
    HOME           stop: all joint velocities to zero
    ENTER          toggle the grip: open the hand to release, close it again
    END            finish the recording after the current episode
Commands decay by `decay` per control step, so a joint stops when its key is let go.
`demos.record.record_teleop` records such sessions into a demonstration file.

Example:
    dydex demos record --source teleop --objects cube --episodes 5 --out out/teleop.h5
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from dydex.envs.handover import HandoverEnv

ARM_DOF = 7
KEY_RIGHT, KEY_LEFT, KEY_DOWN, KEY_UP = 262, 263, 264, 265
KEY_HOME, KEY_END, KEY_ENTER, KEY_KP_ENTER = 268, 269, 257, 335


@dataclass
class TeleopCommand:
    """One control step of teleoperation."""

    arm: np.ndarray = field(default_factory=lambda: np.zeros(ARM_DOF))
    """Normalised arm joint velocities in [-1, 1] (times each actuator's limit: rad/s). Shape: (7,)."""
    grip: float = 1.0
    """Hand closure: 1 the grasp (the "hold" targets), 0 open (the release targets), linear between."""
    done: bool = False
    """The operator asks to finish the recording after this episode."""


class TeleopDevice(Protocol):
    """A source of teleoperation commands."""

    def reset(self) -> None:
        """A new episode starts (the arm is back in the grasp pose)."""
        ...

    def poll(self) -> TeleopCommand:
        """The command for the coming control step (called at 60 Hz)."""
        ...


class ScriptedDevice:
    """Replays commands: a sequence (one per step, the last repeated) or a function of the step.

    Args:
        commands: `TeleopCommand`s, or a callable step -> `TeleopCommand` (step counts from 0 at
            each `reset`).
    """

    def __init__(self, commands: Sequence[TeleopCommand] | Callable[[int], TeleopCommand]) -> None:
        if not callable(commands) and len(commands) == 0:
            raise ValueError("ScriptedDevice needs at least one command")
        self._commands = commands
        self.step = 0

    def reset(self) -> None:
        self.step = 0

    def poll(self) -> TeleopCommand:
        c = self._commands
        cmd = c(self.step) if callable(c) else c[min(self.step, len(c) - 1)]
        self.step += 1
        return cmd


class KeyboardDevice:
    """Keyboard teleoperation through `mujoco.viewer`'s key callback (see the module docstring).

    Args:
        step: velocity increment per key press (normalised units).
        decay: factor applied to every joint's velocity per poll (0: no memory, 1: no decay).
    """

    def __init__(self, step: float = 0.15, decay: float = 0.9) -> None:
        if not 0.0 < step <= 1.0:
            raise ValueError(f"KeyboardDevice.step must be in (0, 1], got {step}")
        if not 0.0 <= decay <= 1.0:
            raise ValueError(f"KeyboardDevice.decay must be in [0, 1], got {decay}")
        self.step, self.decay = step, decay
        self._lock = threading.Lock()
        self._arm = np.zeros(ARM_DOF)
        self.joint = 0
        self._grip = 1.0
        self._done = False

    def key_callback(self, keycode: int) -> None:
        """Pass to `mujoco.viewer.launch_passive(..., key_callback=...)` (runs on the viewer's thread)."""
        with self._lock:
            if keycode == KEY_RIGHT:
                self.joint = (self.joint + 1) % ARM_DOF
            elif keycode == KEY_LEFT:
                self.joint = (self.joint - 1) % ARM_DOF
            elif keycode in (KEY_UP, KEY_DOWN):
                sign = 1.0 if keycode == KEY_UP else -1.0
                self._arm[self.joint] = np.clip(self._arm[self.joint] + sign * self.step, -1.0, 1.0)
            elif keycode == KEY_HOME:
                self._arm[:] = 0.0
            elif keycode in (KEY_ENTER, KEY_KP_ENTER):
                self._grip = 0.0 if self._grip > 0.5 else 1.0
            elif keycode == KEY_END:
                self._done = True

    def reset(self) -> None:
        with self._lock:
            self._arm[:] = 0.0
            self._grip = 1.0

    def stop(self) -> None:
        """End the session after this episode (as the End key does): the viewer was closed."""
        with self._lock:
            self._done = True

    def poll(self) -> TeleopCommand:
        with self._lock:
            cmd = TeleopCommand(arm=self._arm.copy(), grip=self._grip, done=self._done)
            self._arm *= self.decay
        return cmd


class TeleopThrower:
    """Maps a device's commands to the thrower's normalised action (a `ThrowerFn` for `run_episodes`).

    The arm gets the command's joint velocities; the hand interpolates, in action space, between
    the grasp (`env.hold_action()`) and the open hand (`open_hand`, radians, the scripted thrower's
    release targets).
    """

    def __init__(
        self, env: HandoverEnv, device: TeleopDevice, open_hand: Sequence[float] | None = None
    ) -> None:
        from dydex.demos.scripted import ScriptedThrowerConfig

        self.env, self.device = env, device
        idx = env.indices["thrower"]
        lo, hi = idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]
        target = np.asarray(open_hand if open_hand is not None else ScriptedThrowerConfig().open_hand)
        self._open = np.clip(2.0 * (target - lo) / (hi - lo) - 1.0, -1.0, 1.0)
        self._hold = env.hold_action()["thrower"][0]
        self.done = False

    def __call__(self, env: HandoverEnv, obs: dict) -> np.ndarray:
        if env.episode_length[0] == 0:
            self.device.reset()
        cmd = self.device.poll()
        self.done |= bool(cmd.done)
        action = np.tile(self._hold, (env.num_envs, 1))
        action[:, :ARM_DOF] = np.clip(np.asarray(cmd.arm, dtype=float), -1.0, 1.0)
        g = float(np.clip(cmd.grip, 0.0, 1.0))
        action[:, ARM_DOF:] = g * self._hold[ARM_DOF:] + (1.0 - g) * self._open
        return action


def run_teleop(
    env: HandoverEnv,
    device: TeleopDevice,
    episodes: int,
    seed: int = 0,
    frame_fn=None,
    on_episode=None,
    on_step: Callable[[], None] | None = None,
) -> list:
    """Teleoperate env 0 for up to `episodes` episodes (fewer if the device says `done`).

    `on_step()` runs after every control step (the viewer's sync and real-time pacing). Returns the
    finished `Episode`s (see `evaluate.run_episodes`).
    """
    from dydex.demos.evaluate import run_episodes

    if env.num_envs != 1:
        raise ValueError(f"teleoperation drives one env, got num_envs={env.num_envs}")
    thrower = TeleopThrower(env, device)
    return run_episodes(
        env,
        thrower,
        episodes,
        seed,
        frame_fn=frame_fn,
        on_episode=on_episode,
        after_step=on_step,
        stop=lambda: thrower.done,
    )
