"""The `rgb` feature source: head-camera render -> frozen pretrained encoder -> f in R^8 (Eq. 2-3).

    f_t = E(I_t),  I_t the head-camera image of each env after the step's physics (or the reset),
    E the pretrained CBAM-ResNet (frozen, eval mode, `torch.no_grad`), batched over envs.

The env keeps the catcher's history (f_t ... f_{t-5}) itself, as for the geometric source. This
source also keeps, per env, whether the object was seen in the last rendered frame (`visible`:
at least `min_pixels` object pixels in the segmentation), which the env's "object out of view"
failure reads in this mode instead of the geometric projection.

The encoder comes from a checkpoint (default `checkpoints/vision/encoder.pt`; the environment
variable DYDEX_VISION_CHECKPOINT or an `EnvConfig.vision_checkpoint` field, if the env config has
one, override it) and renders at the resolution it was trained at.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dydex.sim.batch_render import RenderConfig
from dydex.vision.camera import HeadCamera
from dydex.vision.encoder import VisionEncoder, load_encoder
from dydex.vision.labels import mask_visible
from dydex.vision.pretrain import DEFAULT_CHECKPOINT

CHECKPOINT_ENV_VAR = "DYDEX_VISION_CHECKPOINT"


class RGBFeatures:
    """f from rendered head-camera images through a frozen encoder.

    Args:
        env: the `HandoverEnv` (its object groups and camera).
        encoder: the encoder; frozen and put in eval mode here.
        resolution: square image side (pixels) to render at (the encoder's training resolution).
        min_pixels: object pixels needed to count as in view.
        batch_size: images per encoder call.
    """

    name = "rgb"

    def __init__(
        self, env: Any, encoder: VisionEncoder, resolution: int, min_pixels: int = 1, batch_size: int = 256
    ) -> None:
        if min_pixels < 1:
            raise ValueError(f"min_pixels must be >= 1, got {min_pixels}")
        self.encoder = encoder.eval()
        for p in self.encoder.parameters():
            p.requires_grad_(False)
        self.camera = HeadCamera(
            env, RenderConfig(width=resolution, height=resolution, camera=env.scene.robot.camera)
        )
        self.min_pixels = int(min_pixels)
        self.batch_size = int(batch_size)
        self.visible = np.zeros(env.num_envs, dtype=bool)
        """Object seen in the last frame rendered for each env. Shape: (num_envs,), bool."""
        self.last_images: np.ndarray | None = None
        """The last rendered images (after background noise), for videos and debugging."""

    def __call__(self, env: Any, env_ids: np.ndarray | None = None) -> np.ndarray:
        """f of the given envs (all if None). Shape: (len(env_ids) or num_envs, 8), float64."""
        rgb, mask = self.camera.render(env, env_ids)
        ids = slice(None) if env_ids is None else np.asarray(env_ids)
        self.visible[ids] = mask_visible(mask, self.min_pixels)
        self.last_images = rgb
        with torch.no_grad():
            f = [self.encoder(rgb[i : i + self.batch_size]) for i in range(0, len(rgb), self.batch_size)]
        return torch.cat(f).double().numpy()

    def close(self) -> None:
        self.camera.close()


@functools.lru_cache(maxsize=4)
def _cached_encoder(path: str) -> tuple[VisionEncoder, int]:
    model, meta = load_encoder(Path(path))
    return model, int(meta["resolution"])


def checkpoint_path(env: Any = None) -> Path:
    """The encoder checkpoint the `rgb` source loads for `env` (see the module docstring)."""
    configured = getattr(getattr(env, "cfg", None), "vision_checkpoint", "") or os.environ.get(
        CHECKPOINT_ENV_VAR, ""
    )
    return Path(configured) if configured else DEFAULT_CHECKPOINT


def rgb_source_factory(
    encoder: VisionEncoder | None = None, resolution: int | None = None, checkpoint: Path | None = None
) -> Callable[[Any], RGBFeatures]:
    """A factory for `register_feature_source("rgb", ...)`.

    With `encoder` (and `resolution`) every env gets that model; otherwise the checkpoint
    (`checkpoint`, else `checkpoint_path(env)`) is loaded once and shared.
    """
    if encoder is not None and resolution is None:
        raise ValueError("rgb_source_factory: give the resolution the encoder expects with the encoder")

    def factory(env: Any) -> RGBFeatures:
        if encoder is not None:
            return RGBFeatures(env, encoder, int(resolution))
        path = Path(checkpoint) if checkpoint is not None else checkpoint_path(env)
        if not path.exists():
            raise FileNotFoundError(
                f"rgb feature source: no encoder checkpoint at {path}; run `dydex vision pretrain` or set "
                f"{CHECKPOINT_ENV_VAR}"
            )
        model, res = _cached_encoder(str(path.resolve()))
        return RGBFeatures(env, model, res)

    return factory


def make_rgb_features(env: Any) -> RGBFeatures:
    """The default `rgb` source of `env`: the checkpoint's encoder (`checkpoint_path`). The feature
    registry (`envs.features`) names this function by its import path."""
    return rgb_source_factory()(env)
