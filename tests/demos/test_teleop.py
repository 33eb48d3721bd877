"""Teleoperation: a scripted device moves the arm as commanded; the keyboard device's key map."""

import numpy as np
import pytest

from dydex.demos.evaluate import make_env
from dydex.demos.teleop import (
    KEY_DOWN,
    KEY_END,
    KEY_ENTER,
    KEY_HOME,
    KEY_RIGHT,
    KEY_UP,
    KeyboardDevice,
    ScriptedDevice,
    TeleopCommand,
    TeleopThrower,
    run_teleop,
)

ELBOW = 3
STEPS = 12


@pytest.fixture()
def env():
    return make_env("cube", 1, randomize=False, num_threads=1, seed=0, episode_length_s=0.25)


def test_scripted_device_moves_the_arm_as_commanded(env):
    """Elbow at +0.1 of its 10 rad/s limit for 12 steps (0.2 s): +0.2 rad; the rest stays put."""
    obs = env.reset(seed=0)
    arm = np.zeros(7)
    arm[ELBOW] = 0.1
    thrower = TeleopThrower(env, ScriptedDevice([TeleopCommand(arm=arm, grip=1.0)]))
    q0 = obs["thrower"][0, :13].copy()
    for _ in range(STEPS):
        obs, *_ = env.step({"thrower": thrower(env, obs), "catcher": env.hold_action()["catcher"]})
    dq = obs["thrower"][0, :13] - q0
    vmax = env.indices["thrower"].ctrl_hi[ELBOW]
    assert vmax == pytest.approx(10.0)
    assert dq[ELBOW] == pytest.approx(0.1 * vmax * STEPS * env.step_dt, rel=0.08)
    others = np.delete(dq[:7], ELBOW)
    assert np.abs(others).max() < 0.02  # the velocity servos hold the other joints
    assert np.abs(dq[7:]).max() < 0.02  # the grasp is kept


def test_grip_zero_opens_the_fingers_and_a_session_records_episodes(env):
    open_cmd = TeleopCommand(grip=0.0)
    device = ScriptedDevice(lambda step: TeleopCommand() if step < 3 else open_cmd)
    frames = lambda env, obs, action: {"action": action, "q_throw": obs["thrower"][:, :13]}  # noqa: E731
    episodes = run_teleop(env, device, episodes=2, seed=0, frame_fn=frames)
    assert len(episodes) == 2
    ep = episodes[0]
    assert ep.frames["action"].shape == (ep.length, 13)
    fingers = ep.frames["q_throw"][:, 9:13]  # index, middle, ring, little
    assert fingers[0].min() > 0.9 and fingers[-1].max() < 0.2  # closed at first, then open
    assert device.step == ep.length  # reset at the new episode's start, then one poll per step


def test_keyboard_device_key_map():
    dev = KeyboardDevice(step=0.2, decay=0.5)
    dev.key_callback(KEY_RIGHT)  # select shoulder roll
    dev.key_callback(KEY_UP)
    dev.key_callback(KEY_UP)
    cmd = dev.poll()
    np.testing.assert_allclose(cmd.arm, [0, 0.4, 0, 0, 0, 0, 0])
    assert dev.poll().arm[1] == pytest.approx(0.2)  # decays by half per poll
    dev.key_callback(KEY_DOWN)
    assert dev.poll().arm[1] == pytest.approx(0.1 - 0.2)
    dev.key_callback(KEY_HOME)
    assert not dev.poll().arm.any()
    dev.key_callback(KEY_ENTER)
    assert dev.poll().grip == 0.0
    dev.key_callback(KEY_END)
    assert dev.poll().done
    with pytest.raises(ValueError, match="step"):
        KeyboardDevice(step=0.0)
