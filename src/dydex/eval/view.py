"""`dydex view`: an external view and the head-camera view of a scene, side by side.

Example:
    dydex view --object cube --out out/view_cube.png
    dydex view --object all --out docs/img/contact_sheet.png   # one panel per catalogue object
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from dydex.assets.objects import TRAIN_OBJECTS, UNSEEN_OBJECTS, resolve_objects
from dydex.assets.scene import Scene, build_scene
from dydex.sim.render import HEAD_CAMERA_GROUPS, FrameRenderer


@dataclass
class ViewConfig:
    """Render the scene at its grasp keyframe from the external and the head camera."""

    object: str = "cube"
    """A catalogue name, "train", "unseen", "all", a comma-separated list, or a user-object file."""
    out: Path = Path("out/view.png")
    """Output PNG."""
    width: int = 480
    """Width of the external view, pixels (the head view is shown at the same height)."""
    height: int = 360
    """Height of both panels, pixels."""
    head_resolution: int = 96
    """Resolution of the head-camera image before it is enlarged for display (the policy's view)."""

    def __post_init__(self) -> None:
        if not 64 <= self.width <= 1280:
            raise ValueError(f"width must be in [64, 1280] pixels, got {self.width}")
        if not 64 <= self.height <= 960:
            raise ValueError(f"height must be in [64, 960] pixels, got {self.height}")
        if not 16 <= self.head_resolution <= 512:
            raise ValueError(f"head_resolution must be in [16, 512] pixels, got {self.head_resolution}")


def _enlarge(image: np.ndarray, height: int) -> np.ndarray:
    """Nearest-neighbour enlargement, so the head view shows its real pixels."""
    rows = np.arange(height) * image.shape[0] // height
    cols = (
        np.arange(height * image.shape[1] // image.shape[0])
        * image.shape[1]
        // max(1, height * image.shape[1] // image.shape[0])
    )
    return image[rows][:, cols]


def render_views(scene: Scene, cfg: ViewConfig) -> np.ndarray:
    """External view beside the enlarged head-camera view at the grasp keyframe. Shape: (H, W, 3) uint8."""
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(scene.grasp_key).id)
    mujoco.mj_forward(model, data)
    with FrameRenderer(model, cfg.width, cfg.height) as ext:
        external = ext.rgb(data, "external")
    with FrameRenderer(model, cfg.head_resolution, cfg.head_resolution) as head:
        head_rgb = head.rgb(data, scene.robot.camera, groups=HEAD_CAMERA_GROUPS)
    gap = np.full((cfg.height, 6, 3), 255, dtype=np.uint8)
    return np.concatenate([external, gap, _enlarge(head_rgb, cfg.height)], axis=1)


def view(cfg: ViewConfig) -> Path:
    """Write the side-by-side view of one object, or a labelled contact sheet of several."""
    import imageio.v3 as iio

    if cfg.object in ("train", "unseen", "all") or "," in cfg.object:
        selection = cfg.object.split(",") if "," in cfg.object else cfg.object
        objects = resolve_objects(selection)
    else:
        objects = resolve_objects(cfg.object)
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    panels = [(obj.name, render_views(build_scene(obj), cfg)) for obj in objects]
    if len(panels) == 1:
        iio.imwrite(cfg.out, panels[0][1])
        return cfg.out

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = 3
    nrows = (len(panels) + ncols - 1) // ncols
    h, w = panels[0][1].shape[:2]
    fig, axes = plt.subplots(nrows, ncols, figsize=(ncols * w / 100, nrows * (h + 30) / 100), dpi=100)
    for ax in np.ravel(axes):
        ax.axis("off")
    for ax, (name, image) in zip(np.ravel(axes), panels, strict=False):
        split = "train" if name in TRAIN_OBJECTS else "unseen" if name in UNSEEN_OBJECTS else "user"
        ax.imshow(image)
        ax.set_title(f"{name} ({split})", fontsize=11)
    fig.tight_layout()
    fig.savefig(cfg.out)
    plt.close(fig)
    return cfg.out
