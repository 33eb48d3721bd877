"""The head camera of every env of a `HandoverEnv`: batched RGB, object masks, background noise.

One `TiledRenderer` per object group (each object has its own compiled scene), all sharing one GL
context. Object colour comes from the env's domain randomisation (the per-env `geom_rgba` the
randomiser writes into the batch); background noise is the paper's image randomisation (Table
"Randomization Parameters": Background, p = 0.3, N(0, 1), additive), applied where the env's
per-episode flag `env.background_noise` is set:

    I'(p) = clip(I(p) / 255 + n(p), 0, 1) * 255,   n(p) ~ N(0, std^2) per pixel and channel,

for the pixels p not on the object, with std = `RandomizationConfig.background_std` (1.0) in units
of the [0, 1] intensity range, drawn fresh every frame from the env's generator (so a rollout stays
a pure function of the seed). At std 1 most background values saturate to 0 or 255: the encoder
has to find the object in salt-and-pepper clutter.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco
import numpy as np

from dydex.sim.batch_render import RenderConfig, TiledRenderer, tile_grid
from dydex.vision.labels import object_mask


def add_background_noise(
    rgb: np.ndarray, mask: np.ndarray, apply: np.ndarray, std: float, rng: np.random.Generator
) -> np.ndarray:
    """Additive Gaussian noise on the background pixels of the flagged images (in place).

    Args:
        rgb: Shape: (N, H, W, 3), uint8.
        mask: object pixels, left untouched. Shape: (N, H, W), bool.
        apply: which images get noise. Shape: (N,), bool.
        std: standard deviation in units of the [0, 1] intensity range.
        rng: the generator the noise is drawn from.
    Returns:
        `rgb`, modified.
    """
    ids = np.flatnonzero(apply)
    if ids.size == 0 or std <= 0:
        return rgb
    noise = rng.normal(0.0, std * 255.0, size=(ids.size, *rgb.shape[1:]))
    noisy = np.clip(rgb[ids] + noise, 0.0, 255.0).round().astype(np.uint8)
    keep = mask[ids][..., None]
    rgb[ids] = np.where(keep, rgb[ids], noisy)
    return rgb


class HeadCamera:
    """Head-camera frames of a `HandoverEnv`'s envs.

    Args:
        env: the env (its object groups, `env.groups`, fix the models and the env-to-group map).
        cfg: image size and render options; the camera name defaults to the env robot's.
    """

    def __init__(self, env: Any, cfg: RenderConfig | None = None) -> None:
        cfg = cfg or RenderConfig(camera=env.scene.robot.camera)
        self.cfg = cfg
        self.num_envs = env.num_envs
        self._gl = None
        self._renderers: list[TiledRenderer] = []
        self._object_geoms: list[int] = []
        self._env_ids: list[np.ndarray] = []
        for g in env.groups:
            gcfg = dataclasses.replace(cfg, max_tiles=min(cfg.max_tiles, len(g.env_ids)))
            if self._gl is None:
                cols, rows = tile_grid(cfg.max_tiles, cfg.width, cfg.height)
                self._gl = mujoco.GLContext(cols * cfg.width, 2 * rows * cfg.height)
            self._renderers.append(TiledRenderer(g.scene.model, gcfg, self._gl))
            self._object_geoms.append(g.scene.model.geom(g.scene.object_geom).id)
            self._env_ids.append(np.asarray(g.env_ids))

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass

    def close(self) -> None:
        """Free the renderers, then the GL context they share."""
        for r in self._renderers:
            r.close()
        self._renderers.clear()
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def render(self, env: Any, env_ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """RGB (with the env's background noise) and object masks of the given envs.

        Args:
            env: the env this camera was built for, at the state to render.
            env_ids: global env indices, or None for all.
        Returns:
            rgb: Shape: (n, H, W, 3), uint8. mask: object pixels, Shape: (n, H, W), bool; rows in
            the order of `env_ids`.
        """
        ids = np.arange(self.num_envs) if env_ids is None else np.asarray(env_ids, dtype=np.int64)
        h, w = self.cfg.height, self.cfg.width
        rgb = np.empty((ids.size, h, w, 3), dtype=np.uint8)
        mask = np.empty((ids.size, h, w), dtype=bool)
        # position of every global env id in the output
        slot = np.full(self.num_envs, -1, dtype=np.int64)
        slot[ids] = np.arange(ids.size)
        for group, renderer, geom, gids in zip(
            env.groups, self._renderers, self._object_geoms, self._env_ids, strict=True
        ):
            local = np.flatnonzero(slot[gids] >= 0)
            if local.size == 0:
                continue
            sim = group.sim
            rgba = sim.expanded("geom_rgba")
            g_rgb, g_seg = renderer.render(
                sim.qpos[local],
                geom_rgba=None if rgba is None else np.asarray(rgba)[local],
                mocap_pos=sim.data("mocap_pos")[local] if sim.model.nmocap else None,
            )
            out = slot[gids[local]]
            rgb[out] = g_rgb
            mask[out] = object_mask(g_seg, geom)
        noise = env.cfg.randomization
        if noise.enabled and noise.background_std > 0:
            add_background_noise(rgb, mask, env.background_noise[ids], noise.background_std, env.rng)
        return rgb, mask
