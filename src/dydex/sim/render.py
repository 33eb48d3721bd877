"""Offscreen rendering of single frames (external view, head camera, segmentation).

Uses `mujoco.Renderer` headless (EGL or OSMesa, chosen by `MUJOCO_GL`, which `dydex` sets to
EGL unless it is already set). Shadows and reflections are off in the scene's visual settings:
on Mesa's llvmpipe they cost ~10x per frame and nothing the policy needs.
"""

from __future__ import annotations

import mujoco
import numpy as np

HEAD_CAMERA_GROUPS = (0, 1, 2)
"""Geom groups the head camera sees: robot, object, world. Not the target marker (group 4)."""


class FrameRenderer:
    """Render RGB or segmentation frames of one model from a named camera.

    Args:
        model: the compiled model.
        width, height: image size in pixels.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        if width < 8 or height < 8:
            raise ValueError(f"image size must be at least 8x8 pixels, got width={width}, height={height}")
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image size {width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        self.model = model
        self._renderer = mujoco.Renderer(model, height=height, width=width)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _options(self, groups: tuple[int, ...] | None) -> mujoco.MjvOption:
        option = mujoco.MjvOption()
        if groups is not None:
            option.geomgroup[:] = 0
            for g in groups:
                option.geomgroup[g] = 1
        return option

    def rgb(self, data: mujoco.MjData, camera: str, groups: tuple[int, ...] | None = None) -> np.ndarray:
        """RGB image. Shape: (height, width, 3), uint8."""
        self._renderer.disable_segmentation_rendering()
        self._renderer.update_scene(data, camera=camera, scene_option=self._options(groups))
        return self._renderer.render().copy()

    def segmentation(
        self, data: mujoco.MjData, camera: str, groups: tuple[int, ...] | None = None
    ) -> np.ndarray:
        """Per-pixel geom id, -1 for background. Shape: (height, width), int32."""
        self._renderer.enable_segmentation_rendering()
        self._renderer.update_scene(data, camera=camera, scene_option=self._options(groups))
        seg = self._renderer.render()
        self._renderer.disable_segmentation_rendering()
        ids = seg[..., 0].astype(np.int32)
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids
