"""Batched offscreen rendering of one camera for N envs: one GL context, optional tiling.

`TiledRenderer` draws the views of N states of one model into viewports (`MjrRect`s) of one
`MjrContext`'s offscreen buffer, `max_tiles` envs per read-back: the RGB tiles in the lower half
and, in the same pass over the envs, the segmentation tiles in the upper half, then one
`mjr_readPixels`. Each env's pose comes in as arrays: its `qpos` (and mocap poses) go into one
scratch `MjData`, `mj_kinematics` + `mj_camlight` place the bodies and the camera. On llvmpipe one
tile per read-back (the default) measured fastest; tiling is there for drivers where a read-back
is a costly synchronisation.

Render profile (`RenderConfig.simplify`). On Mesa's llvmpipe the cost of a frame is geometry, not
pixels: measured on the handover scene, the infinite floor plane (drawn as a grid of up to
`mjMAXPLANEGRID`^2 quads) took ~2.5 ms of CPU per frame and the robot's capsules at the default
tessellation (28 slices x 16 stacks) another ~2.7 ms, against ~0.2 ms for an empty pass; the
readback of a 96 x 96 frame is noise beside them. The render model (a private copy; physics is
untouched) therefore makes the floor a finite plane of `floor_half_size` drawn as one quad, with
its texture repeat scaled so that the checker keeps its size, tessellates round primitives with
`num_slices` x `num_stacks`, and turns MSAA and the skybox (never in the head camera's view) off.
See docs/benchmarks_render.md for what each step buys.

Image conventions: images are top row first, `(height, width, 3)` uint8; segmentation holds MuJoCo
geom ids, -1 where no geom was drawn, as `FrameRenderer.segmentation`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from dydex.sim.render import HEAD_CAMERA_GROUPS

_SEGMENT = (mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR)
MAX_BUFFER = 8192
"""Largest offscreen buffer side (pixels) the tiling asks for; llvmpipe allows 16384."""


@dataclass(frozen=True)
class RenderConfig:
    """Batched camera rendering."""

    width: int = 96
    """Image width, pixels."""
    height: int = 96
    """Image height, pixels."""
    camera: str = "head_rgb"
    """Name of the camera in the model."""
    groups: tuple[int, ...] = HEAD_CAMERA_GROUPS
    """Geom groups drawn (robot, object, world; not the target marker)."""
    max_tiles: int = 1
    """Envs drawn into the framebuffer before one read-back. On llvmpipe 1 (a read-back per env)
    measured 5-15 % faster than 16 tiles per read-back (docs/benchmarks_render.md); a GPU driver,
    where read-back synchronisation costs more, may prefer more."""
    simplify: bool = True
    """Use the render profile (finite one-quad floor, coarser tessellation); see the module docstring."""
    floor_geom: str = "floor"
    """Name of the infinite floor plane the profile makes finite (ignored if the model has none)."""
    floor_half_size: float = 4.0
    """Half side (metres) of the finite floor; the head camera sees ~2.2 m ahead, ~1.8 m to each side."""
    num_slices: int = 12
    """Slices of spheres, capsules, cylinders in the profile (MuJoCo's default: 28)."""
    num_stacks: int = 6
    """Stacks of spheres, capsules, cylinders in the profile (MuJoCo's default: 16)."""
    skybox: bool = False
    """Draw the skybox (invisible behind the backdrop from the head camera; costs a pass)."""

    def __post_init__(self) -> None:
        if not 8 <= self.width <= 1024 or not 8 <= self.height <= 1024:
            raise ValueError(
                f"RenderConfig.width and height must be in [8, 1024] pixels, got {self.width}x{self.height}"
            )
        if self.max_tiles < 1:
            raise ValueError(f"RenderConfig.max_tiles must be >= 1, got {self.max_tiles}")
        if self.floor_half_size <= 0:
            raise ValueError(f"RenderConfig.floor_half_size must be > 0 m, got {self.floor_half_size}")
        if self.num_slices < 3 or self.num_stacks < 2:
            raise ValueError(
                "RenderConfig.num_slices must be >= 3 and num_stacks >= 2, "
                f"got {self.num_slices}, {self.num_stacks}"
            )


def tile_grid(num_tiles: int, width: int, height: int) -> tuple[int, int]:
    """Columns and rows of a near-square grid of `num_tiles` tiles (RGB half only)."""
    cols = max(1, math.ceil(math.sqrt(num_tiles * height / width)))
    cols = min(cols, max(1, MAX_BUFFER // width))
    rows = math.ceil(num_tiles / cols)
    if 2 * rows * height > MAX_BUFFER:
        raise ValueError(
            f"{num_tiles} tiles of {width}x{height} do not fit a {MAX_BUFFER}-pixel buffer: lower max_tiles"
        )
    return cols, rows


def render_model(model: mujoco.MjModel, cfg: RenderConfig, num_tiles: int = 1) -> mujoco.MjModel:
    """A copy of `model` for rendering `num_tiles` tiles per pass: MSAA off, buffer sized, profile applied."""
    m = copy.copy(model)
    cols, rows = tile_grid(num_tiles, cfg.width, cfg.height)
    m.vis.global_.offwidth = cols * cfg.width
    m.vis.global_.offheight = 2 * rows * cfg.height
    m.vis.quality.offsamples = 0  # MSAA would also blend the segmentation's id colours at edges
    if not cfg.simplify:
        return m
    m.vis.quality.numslices = cfg.num_slices
    m.vis.quality.numstacks = cfg.num_stacks
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, cfg.floor_geom)
    if floor >= 0 and m.geom_type[floor] == mujoco.mjtGeom.mjGEOM_PLANE and m.geom_size[floor, 0] <= 0:
        half = cfg.floor_half_size
        # size[2] is the plane's render grid spacing: one quad.
        m.geom_size[floor] = (half, half, 2.0 * half)
        mat = m.geom_matid[floor]
        if mat >= 0 and not m.mat_texuniform[mat]:
            # An infinite plane tiles its texture every 2 / texrepeat m; a finite one stretches
            # texrepeat copies over its 2 * half side: scale so the squares keep their size.
            m.mat_texrepeat[mat] = m.mat_texrepeat[mat] * half
    return m


class TiledRenderer:
    """RGB and segmentation of one camera for many states of one model, tiled into one buffer.

    Args:
        model: the compiled model (copied; later edits do not apply except through `geom_rgba`).
        cfg: image size, camera, tiling and render profile.
        gl_context: a `mujoco.GLContext` to share between renderers; None creates (and owns) one.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cfg: RenderConfig | None = None,
        gl_context: mujoco.GLContext | None = None,
    ) -> None:
        self.cfg = cfg = cfg or RenderConfig()
        self.camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cfg.camera)
        if self.camera_id < 0:
            raise ValueError(f"RenderConfig.camera {cfg.camera!r} is not a camera of the model")
        self.model = render_model(model, cfg, cfg.max_tiles)
        self._data = mujoco.MjData(self.model)
        self._cols, self._rows = tile_grid(cfg.max_tiles, cfg.width, cfg.height)
        self._own_gl = gl_context is None
        if gl_context is None:
            gl_context = mujoco.GLContext(self.model.vis.global_.offwidth, self.model.vis.global_.offheight)
        self._gl = gl_context
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._scene = mujoco.MjvScene(self.model, maxgeom=max(100, 2 * self.model.ngeom))
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 0
        for g in cfg.groups:
            self._option.geomgroup[g] = 1
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.camera_id
        self._buffer = np.empty((0, 0, 3), dtype=np.uint8)  # the last read-back, bottom row first
        self._segid_to_geom: np.ndarray | None = None

    def close(self) -> None:
        """Free the GL resources (the GL context too, if this renderer created it)."""
        if getattr(self, "_ctx", None) is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
            if self._own_gl:
                self._gl.free()

    def __del__(self) -> None:
        # An MjrContext freed by the garbage collector frees its GL objects in whatever context is
        # current then, corrupting another renderer's: free it in ours.
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass

    def __enter__(self) -> TiledRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ tiles

    def _rect(self, k: int, segmentation: bool) -> mujoco.MjrRect:
        """Viewport of tile k; RGB tiles fill the lower half of the buffer, segmentation the upper."""
        w, h = self.cfg.width, self.cfg.height
        row = k // self._cols + (self._rows if segmentation else 0)
        return mujoco.MjrRect((k % self._cols) * w, row * h, w, h)

    def _tile(self, k: int, segmentation: bool) -> np.ndarray:
        r = self._rect(k, segmentation)
        # OpenGL rows run bottom-up: flip each tile to top-row-first.
        return self._buffer[r.bottom : r.bottom + r.height, r.left : r.left + r.width][::-1]

    def _segid_map(self) -> np.ndarray:
        """Lookup from id colour (segid + 1; 0 = nothing drawn) to geom id, -1 for non-geoms.

        Computed once: the geoms the scene holds, and their order, are fixed by the model and the
        options (checked through their count).
        """
        scn = self._scene
        if self._segid_to_geom is None or len(self._segid_to_geom) != scn.ngeom + 1:
            lut = np.full(scn.ngeom + 1, -1, dtype=np.int32)
            for i in range(scn.ngeom):
                g = scn.geoms[i]
                if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                    lut[g.segid + 1] = g.objid
            self._segid_to_geom = lut
        return self._segid_to_geom

    # ------------------------------------------------------------------ API

    def render(
        self,
        qpos: np.ndarray,
        *,
        geom_rgba: np.ndarray | None = None,
        mocap_pos: np.ndarray | None = None,
        mocap_quat: np.ndarray | None = None,
        segmentation: bool = True,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Render the camera for N states: RGB and, optionally, geom-id images.

        Args:
            qpos: joint positions. Shape: (N, nq).
            geom_rgba: per-state geom colours (the env's colour randomisation), or None for the
                model's. Shape: (N, ngeom, 4) in [0, 1].
            mocap_pos, mocap_quat: mocap body poses, world frame, or None for the model's.
                Shape: (N, nmocap, 3), (N, nmocap, 4).
            segmentation: also render the geom-id images (a second full pass).
        Returns:
            rgb: Shape: (N, height, width, 3), uint8. seg: geom ids, -1 for none; Shape:
            (N, height, width), int32; None unless `segmentation`.
        """
        return self._render(qpos, geom_rgba, mocap_pos, mocap_quat, segmentation)

    def _render(self, qpos, geom_rgba, mocap_pos, mocap_quat, segmentation: bool):
        if self._ctx is None:
            raise RuntimeError("TiledRenderer.render called after close()")
        m, d = self.model, self._data
        qpos = np.asarray(qpos, dtype=np.float64)
        if qpos.ndim != 2 or qpos.shape[1] != m.nq:
            raise ValueError(f"qpos must have shape (N, nq={m.nq}), got {qpos.shape}")
        n = qpos.shape[0]
        if geom_rgba is not None and np.shape(geom_rgba) != (n, m.ngeom, 4):
            raise ValueError(
                f"geom_rgba must have shape (N, ngeom, 4) = {(n, m.ngeom, 4)}, got {np.shape(geom_rgba)}"
            )
        base_rgba = m.geom_rgba.copy()
        h, w = self.cfg.height, self.cfg.width
        rgb = np.empty((n, h, w, 3), dtype=np.uint8)
        seg = np.empty((n, h, w), dtype=np.int32) if segmentation else None
        self._gl.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        try:
            for start in range(0, n, self.cfg.max_tiles):
                stop = min(n, start + self.cfg.max_tiles)
                for k, i in enumerate(range(start, stop)):
                    d.qpos[:] = qpos[i]
                    if mocap_pos is not None:
                        d.mocap_pos[:] = mocap_pos[i]
                    if mocap_quat is not None:
                        d.mocap_quat[:] = mocap_quat[i]
                    if geom_rgba is not None:
                        m.geom_rgba[:] = geom_rgba[i]
                    mujoco.mj_kinematics(m, d)
                    mujoco.mj_camlight(m, d)
                    self._draw(k, segmentation)
                self._read(stop - start, segmentation)
                for k, i in enumerate(range(start, stop)):
                    rgb[i] = self._tile(k, False)
                    if seg is not None:
                        seg[i] = self._decode(self._tile(k, True))
        finally:
            m.geom_rgba[:] = base_rgba
        return rgb, seg

    def _draw(self, k: int, segmentation: bool) -> None:
        """Draw tile k: RGB in the lower half, with `segmentation` the id colours in the upper."""
        scn = self._scene
        mujoco.mjv_updateScene(
            self.model, self._data, self._option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, scn
        )
        scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = self.cfg.skybox
        mujoco.mjr_render(self._rect(k, False), scn, self._ctx)
        if segmentation:
            for flag in _SEGMENT:
                scn.flags[flag] = 1
            mujoco.mjr_render(self._rect(k, True), scn, self._ctx)
            for flag in _SEGMENT:
                scn.flags[flag] = 0
            self._segid_map()

    def _read(self, num_tiles: int, segmentation: bool) -> None:
        """Read back the rows that hold the first `num_tiles` tiles (both halves if segmentation)."""
        rows = math.ceil(num_tiles / self._cols)
        cols = min(num_tiles, self._cols)
        top = (self._rows + rows if segmentation else rows) * self.cfg.height
        width = cols * self.cfg.width
        if self._buffer.shape[:2] != (top, width):
            self._buffer = np.empty((top, width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(self._buffer, None, mujoco.MjrRect(0, 0, width, top), self._ctx)

    def _decode(self, tile: np.ndarray) -> np.ndarray:
        """Id colours (r + 256 g + 65536 b = segid + 1) to geom ids. Shape: (h, w) int32."""
        t = tile.astype(np.int32)
        code = t[..., 0] | (t[..., 1] << 8) | (t[..., 2] << 16)
        lut = self._segid_map()
        return lut[np.minimum(code, len(lut) - 1)]
