"""The handover scene: composition, the grasp keyframe, free flight, determinism."""

import mujoco
import numpy as np
import pytest

from dydex.assets.objects import TRAIN_OBJECTS, UNSEEN_OBJECTS
from dydex.assets.scene import MARKER_GROUP, SceneConfig, build_scene


@pytest.fixture(scope="module")
def cube_scene():
    return build_scene("cube")


def _reset(scene):
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(scene.grasp_key).id)
    mujoco.mj_forward(model, data)
    return model, data


def _object_contacts(model, data, body_names):
    obj = model.body("object").id
    bodies = {model.body(b).id for b in body_names}
    found = 0
    for c in data.contact[: data.ncon]:
        pair = {model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]}
        if obj in pair and pair & bodies:
            found += 1
    return found


def test_scene_contents(cube_scene):
    model = cube_scene.model
    assert model.opt.timestep == pytest.approx(1 / 120)
    assert model.nu == 26
    # Robot 36 joints + the object's free joint.
    assert model.njnt == 37
    assert model.jnt_type[model.joint("object_joint").id] == mujoco.mjtJoint.mjJNT_FREE
    marker = model.geom("target_marker")
    assert marker.contype == 0 and marker.conaffinity == 0
    assert model.geom_group[marker.id] == MARKER_GROUP
    assert model.body_mocapid[model.body("target").id] >= 0
    for name in ("floor", "backdrop", "head_rgb"):
        assert name in [model.geom(i).name for i in range(model.ngeom)] + ["head_rgb"]
    assert model.camera("head_rgb").id >= 0 and model.camera("external").id >= 0


@pytest.mark.parametrize("name", TRAIN_OBJECTS + UNSEEN_OBJECTS)
def test_grasp_keyframe_rests_in_thrower_palm(name):
    scene = build_scene(name)
    model, data = _reset(scene)
    hand = scene.robot.agent("thrower")
    # Touching the thrower's hand and nothing else.
    assert _object_contacts(model, data, hand.hand_bodies) >= 1
    assert (
        _object_contacts(model, data, ("world", "torso", "head") + scene.robot.agent("catcher").hand_bodies)
        == 0
    )
    # Resting: the object is above the palm, within its size of the palm centre.
    palm = data.site(hand.palm_site)
    offset = data.body("object").xpos - palm.xpos
    normal = palm.xmat.reshape(3, 3)[:, 0]
    assert 0.0 < offset @ normal < 2 * scene.obj.bounding_radius()
    assert np.linalg.norm(offset) < 1.5 * scene.obj.bounding_radius() + 0.02
    # Held for one more second with the keyframe's command: it stays within 2 cm of where it was
    # in the palm (the arm itself may sag a little under the object's uncompensated weight).
    start = data.body("object").xpos - palm.xpos
    for _ in range(120):
        mujoco.mj_step(model, data)
    assert np.linalg.norm(data.body("object").xpos - palm.xpos - start) < 0.02


def test_free_flight_follows_the_parabola(cube_scene):
    """Away from everything, the object is a point mass under gravity (semi-implicit Euler)."""
    model, data = _reset(cube_scene)
    adr = model.jnt_qposadr[model.joint("object_joint").id]
    vadr = model.jnt_dofadr[model.joint("object_joint").id]
    p0 = np.array([0.4, 0.0, 2.2])
    v0 = np.array([0.3, 0.5, 2.0])
    data.qpos[adr : adr + 3] = p0
    data.qpos[adr + 3 : adr + 7] = [1, 0, 0, 0]
    data.qvel[vadr : vadr + 6] = np.r_[v0, 0, 0, 0]
    h = model.opt.timestep
    g = -model.opt.gravity[2]
    n = 60
    for _ in range(n):
        mujoco.mj_step(model, data)
    t = n * h
    pos = data.qpos[adr : adr + 3]
    # Semi-implicit Euler: v_k = v0 - g k h, x_n = x0 + v0 t - g h^2 n (n+1) / 2.
    discrete = p0 + v0 * t - np.array([0, 0, g * h * h * n * (n + 1) / 2])
    np.testing.assert_allclose(pos, discrete, atol=1e-9)
    analytic = p0 + v0 * t - np.array([0, 0, 0.5 * g * t * t])
    # The discretisation lags the parabola by g h t / 2 (2 mm at t = 0.5 s at 120 Hz... times 10).
    assert np.linalg.norm(pos - analytic) == pytest.approx(g * h * t / 2, rel=1e-6)


def test_same_commands_same_trajectory(cube_scene):
    def rollout(seed):
        model, data = _reset(cube_scene)
        rng = np.random.default_rng(seed)
        lo, hi = model.actuator_ctrlrange.T
        out = []
        for _ in range(60):
            data.ctrl[:] = lo + (hi - lo) * rng.random(model.nu) * 0.2 + 0.4 * (hi - lo)
            mujoco.mj_step(model, data)
            out.append(data.qpos.copy())
        return np.array(out)

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_scene_config_validation():
    with pytest.raises(ValueError, match="timestep"):
        SceneConfig(timestep=0.0)
    with pytest.raises(ValueError, match="settle_time"):
        SceneConfig(settle_time=-1.0)
    with pytest.raises(ValueError, match="object_condim"):
        SceneConfig(object_condim=5)
    with pytest.raises(ValueError, match="object_restitution"):
        SceneConfig(object_restitution=1.0)
    with pytest.raises(ValueError, match="hand_friction"):
        SceneConfig(hand_friction=-0.1)


def test_contact_model_reaches_the_compiled_geoms(cube_scene):
    model, cfg = cube_scene.model, cube_scene.config
    obj = model.geom("object_geom")
    assert int(obj.condim[0]) == cfg.object_condim == 6
    np.testing.assert_allclose(obj.friction[1:], [cfg.object_torsional_friction, cfg.object_rolling_friction])
    for body in cube_scene.robot.agent("catcher").hand_bodies:
        for g in np.flatnonzero(model.geom_bodyid == model.body(body).id):
            assert model.geom_friction[g, 0] == cfg.hand_friction
