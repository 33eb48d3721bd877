"""Batched tiled rendering: equal to one mujoco.Renderer per frame, tiling-independent, per-env colours."""

import dydex  # noqa: F401  (first: it points MuJoCo at headless EGL before mujoco is imported)

# isort: split
import mujoco
import numpy as np
import pytest

from dydex.assets.scene import build_scene
from dydex.sim.batch_render import RenderConfig, TiledRenderer, render_model, tile_grid
from dydex.sim.render import HEAD_CAMERA_GROUPS

RES = 48


@pytest.fixture(scope="module")
def scene():
    return build_scene("cube")


@pytest.fixture(scope="module")
def states(scene):
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(scene.grasp_key).id)
    rng = np.random.default_rng(0)
    n = 5
    qpos = np.tile(data.qpos, (n, 1))
    adr = model.jnt_qposadr[model.joint(scene.object_joint).id]
    qpos[:, :adr] += rng.normal(0.0, 0.15, (n, adr))  # robot joints come before the object's
    qpos[:, adr : adr + 3] = np.array([0.55, -0.05, 1.15]) + rng.uniform(-0.2, 0.2, (n, 3))
    rgba = np.tile(model.geom_rgba, (n, 1, 1))
    rgba[:, model.geom(scene.object_geom).id, :3] = rng.uniform(0.0, 1.0, (n, 3))
    return qpos, rgba


def naive(model, qpos, rgba):
    """One mujoco.Renderer, one update_scene + render per frame (the baseline)."""
    renderer = mujoco.Renderer(model, RES, RES)
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    for g in HEAD_CAMERA_GROUPS:
        option.geomgroup[g] = 1
    data = mujoco.MjData(model)
    base = model.geom_rgba.copy()
    rgb, seg = [], []
    for q, c in zip(qpos, rgba, strict=True):
        data.qpos[:] = q
        model.geom_rgba[:] = c
        mujoco.mj_forward(model, data)
        for segment in (False, True):
            if segment:
                renderer.enable_segmentation_rendering()
            else:
                renderer.disable_segmentation_rendering()
            renderer.update_scene(data, camera="head_rgb", scene_option=option)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
            out = renderer.render()
            if segment:
                ids = out[..., 0].copy()
                ids[out[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
                seg.append(ids)
            else:
                rgb.append(out)
    model.geom_rgba[:] = base
    renderer.close()
    return np.stack(rgb), np.stack(seg)


def test_batched_equals_naive_render(scene, states):
    qpos, rgba = states
    with TiledRenderer(scene.model, RenderConfig(width=RES, height=RES, max_tiles=4)) as tiled:
        rgb, seg = tiled.render(qpos, geom_rgba=rgba)
        ref_rgb, ref_seg = naive(tiled.model, qpos, rgba)
    assert rgb.shape == (5, RES, RES, 3) and rgb.dtype == np.uint8
    assert seg.shape == (5, RES, RES) and seg.dtype == np.int32
    np.testing.assert_array_equal(seg, ref_seg)
    # Rasterising in another viewport of the buffer can round a shade by one level, nothing more.
    diff = np.abs(rgb.astype(int) - ref_rgb)
    assert diff.max() <= 1 and (diff > 0).mean() < 0.05


def test_tiling_does_not_change_the_images(scene, states):
    qpos, rgba = states
    out = []
    for tiles in (1, 2, 8):
        with TiledRenderer(scene.model, RenderConfig(width=RES, height=RES, max_tiles=tiles)) as r:
            out.append(r.render(qpos, geom_rgba=rgba))
    for rgb, seg in out[1:]:
        np.testing.assert_array_equal(seg, out[0][1])
        assert np.abs(rgb.astype(int) - out[0][0]).max() <= 1


def test_colours_reach_only_the_object(scene, states):
    qpos, rgba = states
    obj = scene.model.geom(scene.object_geom).id
    with TiledRenderer(scene.model, RenderConfig(width=RES, height=RES)) as r:
        rgb, seg = r.render(qpos, geom_rgba=rgba)
        plain, _ = r.render(qpos)
        rgb_only, none = r.render(qpos, geom_rgba=rgba, segmentation=False)
    assert none is None
    np.testing.assert_array_equal(rgb_only, rgb)
    on_object = seg == obj
    assert on_object.sum(axis=(1, 2)).min() > 0  # the states keep the object in view
    changed = np.any(rgb != plain, axis=-1)
    assert changed[on_object].mean() > 0.9 and not changed[~on_object].any()


def test_render_profile_keeps_the_look_and_the_background_covered(scene, states):
    qpos, _ = states
    full = RenderConfig(width=RES, height=RES, simplify=False)
    with (
        TiledRenderer(scene.model, RenderConfig(width=RES, height=RES)) as fast,
        TiledRenderer(scene.model, full) as ref,
    ):
        a, seg = fast.render(qpos)
        b, _ = ref.render(qpos)
    assert not (seg == -1).any()  # floor and backdrop fill the view: no skybox needed
    assert np.abs(a.astype(int) - b).mean() < 6.0  # of 255: coarser capsules and floor shading


def test_render_model_and_grid(scene):
    model = render_model(scene.model, RenderConfig(width=64, height=32), num_tiles=10)
    cols, rows = tile_grid(10, 64, 32)
    assert cols * rows >= 10
    assert (model.vis.global_.offwidth, model.vis.global_.offheight) == (cols * 64, 2 * rows * 32)
    assert model.vis.quality.offsamples == 0
    floor = model.geom("floor").id
    assert model.geom_size[floor, 0] == 4.0 and scene.model.geom_size[floor, 0] == 0.0  # a copy


def test_bad_inputs(scene):
    with pytest.raises(ValueError, match="RenderConfig.camera"):
        TiledRenderer(scene.model, RenderConfig(camera="nope"))
    with pytest.raises(ValueError, match="RenderConfig.width"):
        RenderConfig(width=4)
    with TiledRenderer(scene.model, RenderConfig(width=RES, height=RES)) as r:
        with pytest.raises(ValueError, match="qpos"):
            r.render(np.zeros((2, 3)))
