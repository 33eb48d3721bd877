"""Vision (paper §III-B.1): head-camera frames, mask labels, the CBAM-ResNet encoder, pretraining.

Importing this package registers the `rgb` feature source, so that `EnvConfig(feature_source="rgb")`
builds `RGBFeatures` with the pretrained encoder (`source.checkpoint_path`).
"""

from dydex.envs.features import register_feature_source
from dydex.vision.camera import HeadCamera, add_background_noise
from dydex.vision.encoder import EncoderConfig, VisionEncoder, load_encoder, save_encoder
from dydex.vision.labels import mask_labels, mask_visible, object_mask
from dydex.vision.pretrain import PretrainConfig, VisionEvalConfig, evaluate, pretrain
from dydex.vision.source import RGBFeatures, rgb_source_factory


def register_rgb_source() -> None:
    """(Re-)register the `rgb` feature source with the default, checkpoint-loading factory."""
    register_feature_source("rgb", rgb_source_factory())


register_rgb_source()

__all__ = [
    "EncoderConfig",
    "HeadCamera",
    "PretrainConfig",
    "RGBFeatures",
    "VisionEncoder",
    "VisionEvalConfig",
    "add_background_noise",
    "evaluate",
    "load_encoder",
    "mask_labels",
    "mask_visible",
    "object_mask",
    "pretrain",
    "register_rgb_source",
    "rgb_source_factory",
    "save_encoder",
]
