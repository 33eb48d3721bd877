"""Visual-feature sources `f in R^8` for the observations (paper Eq. 2-3).

A source maps the simulator's state to one 8-vector per env. `geometric` computes, without
rendering, the image quantities the vision encoder is pretrained to regress, from the object's
pose and the head camera's pose and intrinsics; `none` returns zeros (the paper's open-loop
ablation). The RGB source (rendered images through the pretrained encoder) implements the same
protocol and is selected by the same config field.

Image coordinates are normalised to [0, 1]: x to the right, y downward, (0, 0) the top-left
corner of the image; pixel (row r, column c) of an H x W image has its centre at
((c + 1/2) / W, (r + 1/2) / H).
The geometric vector is
    f = (delta, x_c, y_c, x_min, y_min, x_max, y_max, visible)
delta: the object's share of the image's pixels; (x_c, y_c): the projection of its centre;
the bounding box of its projected bounding-box corners, clipped to the image; visible: 1 if the
centre projects inside the image in front of the camera. An invisible object gives f = 0.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from dydex.assets.objects import ObjectSpec

FEATURE_DIM = 8
FEATURE_SOURCES = ("geometric", "none", "rgb")


class FeatureInputs(Protocol):
    """What a feature source reads from the env (all arrays batched over envs)."""

    object_pos: np.ndarray  # (N, 3) world
    object_mat: np.ndarray  # (N, 3, 3) object-to-world rotation
    camera_pos: np.ndarray  # (N, 3) world
    camera_mat: np.ndarray  # (N, 3, 3) camera-to-world rotation (columns: camera x, y, z axes)
    object_index: np.ndarray  # (N,) index into the env's object list


class FeatureSource(Protocol):
    """Computes `f`. Shape: (num_envs, 8), float64."""

    name: str

    def __call__(self, inputs: FeatureInputs, env_ids: np.ndarray | None = None) -> np.ndarray: ...


def surface_area(obj: ObjectSpec) -> float:
    """Surface area of an object in m^2 (meshes: the sum of their triangles)."""
    s = obj.size
    if obj.shape == "box":
        x, y, z = s
        return 2.0 * (x * y + y * z + z * x)
    if obj.shape == "sphere":
        return 4.0 * np.pi * s[0] ** 2
    if obj.shape == "cylinder":
        r, h = s
        return 2.0 * np.pi * r * (r + h)
    if obj.shape == "capsule":
        r, length = s
        return 4.0 * np.pi * r**2 + 2.0 * np.pi * r * (length - 2.0 * r)
    mesh = obj.mesh_data()
    tri = mesh.vertices[mesh.faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def project(points: np.ndarray, camera_pos: np.ndarray, camera_mat: np.ndarray, focal: float, aspect: float):
    """Project world points into normalised image coordinates of a MuJoCo camera.

    MuJoCo cameras look along their local -z with +y up. With `focal` = 1 / tan(fovy / 2):
    u = focal x_c / (aspect d), v = focal y_c / d in [-1, 1], d = -z_c the depth; image
    x = (u + 1) / 2, y = (1 - v) / 2.

    Args:
        points: Shape: (N, K, 3) world.
        camera_pos: Shape: (N, 3). camera_mat: Shape: (N, 3, 3).
    Returns:
        xy: Shape: (N, K, 2). depth: Shape: (N, K) metres.
    """
    local = np.einsum("nji,nkj->nki", camera_mat, points - camera_pos[:, None, :])
    depth = -local[..., 2]
    safe = np.where(depth > 1e-6, depth, 1e-6)
    u = focal * local[..., 0] / (aspect * safe)
    v = focal * local[..., 1] / safe
    return np.stack([(u + 1.0) * 0.5, (1.0 - v) * 0.5], axis=-1), depth


class GeometricFeatures:
    """The `geometric` source: f from the object pose and the camera intrinsics, no rendering.

    delta is approximated from Cauchy's theorem (a convex body's silhouette area averaged over
    directions is a quarter of its surface area): delta = (S / 4) (focal / d)^2 / (4 aspect),
    scaled by the part of its projected box that lies inside the image. Exact for a sphere on the
    optical axis; for elongated objects within about a factor of 2 of the true pixel share.
    """

    name = "geometric"

    def __init__(self, objects: list[ObjectSpec], fovy_deg: float, aspect: float = 1.0) -> None:
        if not 0.0 < fovy_deg < 180.0:
            raise ValueError(f"fovy_deg must be in (0, 180) degrees, got {fovy_deg}")
        self.focal = 1.0 / np.tan(np.deg2rad(fovy_deg) / 2.0)
        self.aspect = float(aspect)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        self._corners = np.stack([signs * o.half_extents() for o in objects])  # (K, 8, 3)
        self._area = np.array([surface_area(o) for o in objects])

    def __call__(self, inputs: FeatureInputs, env_ids: np.ndarray | None = None) -> np.ndarray:
        idx = slice(None) if env_ids is None else env_ids
        obj = inputs.object_index[idx]
        pos, mat = inputs.object_pos[idx], inputs.object_mat[idx]
        cam_pos, cam_mat = inputs.camera_pos[idx], inputs.camera_mat[idx]
        corners = pos[:, None, :] + np.einsum("nij,nkj->nki", mat, self._corners[obj])
        pts = np.concatenate([pos[:, None, :], corners], axis=1)
        xy, depth = project(pts, cam_pos, cam_mat, self.focal, self.aspect)
        centre, d = xy[:, 0], depth[:, 0]
        visible = (d > 1e-3) & np.all((centre >= 0.0) & (centre <= 1.0), axis=-1)
        box = xy[:, 1:]
        lo = np.clip(box.min(axis=1), 0.0, 1.0)
        hi = np.clip(box.max(axis=1), 0.0, 1.0)
        full = np.prod(box.max(axis=1) - box.min(axis=1), axis=-1)
        inside = np.prod(hi - lo, axis=-1) / np.maximum(full, 1e-12)
        safe_d = np.maximum(d, 1e-3)
        delta = self._area[obj] / 4.0 * (self.focal / safe_d) ** 2 / (4.0 * self.aspect) * inside
        f = np.concatenate(
            [np.minimum(delta, 1.0)[:, None], centre, lo, hi, np.ones_like(d)[:, None]], axis=1
        )
        f[~visible] = 0.0
        return f


class NoFeatures:
    """The `none` source: f = 0 (the paper's open-loop ablation, no visual feedback)."""

    name = "none"

    def __call__(self, inputs: FeatureInputs, env_ids: np.ndarray | None = None) -> np.ndarray:
        n = len(inputs.object_index) if env_ids is None else len(env_ids)
        return np.zeros((n, FEATURE_DIM))


def object_visible(f: np.ndarray) -> np.ndarray:
    """The visibility flag of a geometric feature vector. Shape: (num_envs,) bool."""
    return f[:, 7] > 0.5


# name -> factory(env) building the source for a HandoverEnv, or the import path of one
# ("package.module:attribute", loaded on first use: the encoder and renderer of "rgb" load only when
# asked for, and this module imports nothing of theirs). `EnvConfig.feature_source` also takes an
# import path directly: a new source is one new module, nothing here changes.
_FACTORIES: dict[str, Callable[[Any], FeatureSource] | str] = {
    "rgb": "dydex.vision.source:make_rgb_features",
}


def is_import_path(name: str) -> bool:
    """Whether `name` reads "package.module:attribute"."""
    module, sep, attr = name.partition(":")
    return bool(
        sep and module and attr and all(p.isidentifier() for p in module.split(".")) and attr.isidentifier()
    )


def register_feature_source(name: str, factory: Callable[[Any], FeatureSource] | str) -> None:
    """Make `EnvConfig(feature_source=name)` build its source with `factory(env)` (a callable, or the
    import path of one)."""
    if name not in FEATURE_SOURCES:
        raise ValueError(f"feature source name must be one of {FEATURE_SOURCES}, got {name!r}")
    _FACTORIES[name] = factory


def _load(path: str) -> Callable[[Any], FeatureSource]:
    import importlib

    module, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"feature source {path!r} cannot be loaded: {exc}") from exc


def make_feature_source(name: str, env: Any) -> FeatureSource:
    """Build the registered source `name` (or the one at import path `name`) for `env`."""
    factory = _FACTORIES.get(name, name if is_import_path(name) else None)
    if factory is None:
        raise ValueError(
            f"feature_source {name!r} is not available; registered: {sorted(_FACTORIES)}, or give "
            "'package.module:factory'"
        )
    if isinstance(factory, str):
        factory = _load(factory)
    return factory(env)


register_feature_source("geometric", lambda env: env.geometric_features)
register_feature_source("none", lambda env: NoFeatures())
