"""Touch: a MuJoCo contact, or a hand-object distance below SceneConfig.touch_tolerance."""

import mujoco
import numpy as np
import pytest

from dydex.assets.scene import Scene, SceneConfig, build_scene
from dydex.envs import EnvConfig, HandoverEnv
from dydex.envs.terminations import hand_touches
from dydex.experts import ScriptedCatcher
from dydex.sim.contacts import add_distance_sensor


def _two_spheres(gap: float, cutoff: float) -> float:
    """The distance sensor's reading between two 0.1 m spheres whose surfaces are `gap` apart."""
    spec = mujoco.MjSpec()
    for name, x in (("a", 0.0), ("b", 0.2 + gap)):
        body = spec.worldbody.add_body(name=name, pos=[x, 0.0, 0.0])
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.1, 0, 0])
    add_distance_sensor(spec, "d", body1="a", body2="b", cutoff=cutoff)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return float(data.sensor("d").data[0])


def test_distance_sensor_reads_the_gap_and_clamps_at_the_cutoff():
    assert _two_spheres(0.0005, 0.001) == pytest.approx(0.0005, abs=1e-9)
    assert _two_spheres(-0.0002, 0.001) == pytest.approx(-0.0002, abs=1e-9)  # penetration
    assert _two_spheres(0.05, 0.001) == pytest.approx(0.001)  # farther than the cutoff
    with pytest.raises(ValueError, match="cutoff must be > 0 m"):
        _two_spheres(0.0, 0.0)


def test_scene_has_one_distance_sensor_per_hand_body():
    scene = build_scene("cube")
    for agent in ("thrower", "catcher"):
        names = scene.hand_distance_sensors(agent)
        assert len(names) == 12  # palm, 4 fingers x 2 links, thumb x 3 links
        for name in names:
            assert scene.model.sensor(name).type[0] == mujoco.mjtSensor.mjSENS_GEOMDIST
    off = build_scene("cube", SceneConfig(touch_tolerance=0.0))
    assert off.hand_distance_sensors("catcher") == ()
    assert off.model.nsensor == scene.model.nsensor - 24
    with pytest.raises(ValueError, match=r"SceneConfig.touch_tolerance must be >= 0"):
        SceneConfig(touch_tolerance=-0.001)
    assert Scene.hand_object_sensor("catcher") == "catcher_hand_object"


def test_an_object_at_rest_in_the_hand_stays_touched_under_action_noise():
    """With randomisation on, the per-step action noise jiggles the closed hand: MuJoCo's contact
    list loses a resting object for single steps at a fraction of a millimetre; touch does not."""
    env = HandoverEnv(EnvConfig(num_envs=8, objects="cone", catch_start_prob=1.0), seed=3)
    env.reset(seed=3)
    action = env.hold_action()
    action["catcher"][:, 7:] = ScriptedCatcher(env).closed_hand
    raw_lost, touched = 0, []
    for step in range(150):
        *_, info = env.step(action)
        assert not info["done"].any()
        if step >= 30:
            raw = env.contact_count(Scene.hand_object_sensor("catcher")) > 0
            raw_lost += int((~raw).sum())
            touched.append(info["contact"]["catcher"].copy())
            np.testing.assert_array_equal(hand_touches(env, "catcher"), info["contact"]["catcher"])
    assert np.all(touched)
    assert raw_lost > 0, "the raw contact flag no longer flickers here: this test guards nothing"
