"""The vision encoder (paper §III-B.1): a small ResNet with CBAM attention, a 2-layer MLP, f in R^8.

    I (N, H, W, 3) uint8 --normalise--> stem conv 3x3 /2 --> [BasicBlock /2 + CBAM] x stages
        --> spatial soft-argmax keypoints + mean per channel --> Linear -> ReLU -> Linear --> f (N, 8)
    pretraining only: linear head f --> (delta, x_c, y_c)      L = || f_o - f_i ||_2^2   (Eq. 11)
    or, with target "geometric", f itself --> the geometric source's f of the frame's state

CBAM (Woo et al. 2018), after each residual block's second convolution, before the skip sum:
    channel attention  M_c = sigmoid(MLP(avgpool(F)) + MLP(maxpool(F)))         F' = M_c * F
    spatial attention  M_s = sigmoid(conv7x7([mean_c(F'); max_c(F')]))           F'' = M_s * F'

Sizing (CPU): channels (16, 32, 48), the last map at 1/8 of the input (12 x 12 at 96 px); the
parameter and FLOP counts are in docs/benchmarks_render.md. Where the paper is silent we choose
what carries position to the MLP: the centroid labels are positions, which a global average
would wash out. Each channel's spatial soft-argmax (a keypoint, as in deep spatial autoencoders
for visuomotor policies) does carry it, and is independent of the input resolution; coordinate
channels (CoordConv) feed every block for the same reason. pooling="grid" (average pool to P x P
cells, flattened) is the plain alternative.

Input normalisation happens inside: x / 255, then (x - 0.5) / 0.25 per channel.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from dydex.envs.features import FEATURE_DIM
from dydex.vision.labels import LABEL_DIM, TARGETS

CHECKPOINT_VERSION = 1
POOLINGS = ("keypoints", "grid")


@dataclass(frozen=True)
class EncoderConfig:
    """Architecture of the CBAM-ResNet encoder."""

    channels: tuple[int, ...] = (16, 32, 48)
    """Stem channels, then one residual stage per further entry (each halves the resolution)."""
    blocks_per_stage: int = 1
    """Residual blocks per stage (the first of each downsamples)."""
    cbam_reduction: int = 4
    """Channel-attention MLP bottleneck ratio."""
    spatial_kernel: int = 7
    """Kernel size of the spatial-attention convolution (odd)."""
    pooling: str = "keypoints"
    """How the last feature map becomes a vector: "keypoints" (per channel, the spatial soft-argmax
    (E[x], E[y]) and the mean activation) or "grid" (average pool to `pool` x `pool` cells)."""
    pool: int = 4
    """Side of the grid for pooling="grid"."""
    hidden: int = 128
    """Width of the MLP's hidden layer."""
    feature_dim: int = FEATURE_DIM
    """Size of the embedding f (the paper's 8)."""
    coords: bool = True
    """Append normalised (x, y) pixel-coordinate channels to every residual block's input (CoordConv)."""
    target: str = "mask"
    """What pretraining regresses (`labels.TARGETS`): "mask", the paper's (delta, x_c, y_c) from the
    object mask through a linear head on f (Eq. 11); "geometric", f itself regressing the geometric
    feature source's 8-vector (centroid, area share, bounding box, visibility) of the frame's state,
    so that f means what the geometric-feature policies read (no head)."""

    def __post_init__(self) -> None:
        if len(self.channels) < 2 or any(c < 1 for c in self.channels):
            raise ValueError(f"EncoderConfig.channels needs >= 2 positive entries, got {self.channels}")
        if self.blocks_per_stage < 1:
            raise ValueError(f"EncoderConfig.blocks_per_stage must be >= 1, got {self.blocks_per_stage}")
        if self.cbam_reduction < 1:
            raise ValueError(f"EncoderConfig.cbam_reduction must be >= 1, got {self.cbam_reduction}")
        if self.spatial_kernel < 1 or self.spatial_kernel % 2 == 0:
            raise ValueError(f"EncoderConfig.spatial_kernel must be odd and >= 1, got {self.spatial_kernel}")
        if self.pooling not in POOLINGS:
            raise ValueError(f"EncoderConfig.pooling must be one of {POOLINGS}, got {self.pooling!r}")
        if self.target not in TARGETS:
            raise ValueError(f"EncoderConfig.target must be one of {tuple(TARGETS)}, got {self.target!r}")
        if self.target == "geometric" and self.feature_dim != FEATURE_DIM:
            raise ValueError(
                f"EncoderConfig.feature_dim must be {FEATURE_DIM} with target 'geometric' (f is the "
                f"geometric source's vector), got {self.feature_dim}"
            )
        if self.pool < 1 or self.hidden < 1 or self.feature_dim < 1:
            raise ValueError(
                "EncoderConfig.pool, hidden and feature_dim must be >= 1, "
                f"got {self.pool}, {self.hidden}, {self.feature_dim}"
            )


class ChannelAttention(nn.Module):
    """M_c = sigmoid(MLP(avgpool F) + MLP(maxpool F)), shared MLP C -> C/r -> C. Shape: (N, C, 1, 1)."""

    def __init__(self, channels: int, reduction: int) -> None:
        super().__init__()
        mid = max(1, channels // reduction)
        self.mlp = nn.Sequential(
            nn.Conv2d(channels, mid, 1), nn.ReLU(inplace=True), nn.Conv2d(mid, channels, 1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        avg = self.mlp(x.mean(dim=(2, 3), keepdim=True))
        mx = self.mlp(x.amax(dim=(2, 3), keepdim=True))
        return torch.sigmoid(avg + mx)


class SpatialAttention(nn.Module):
    """M_s = sigmoid(conv([mean over channels; max over channels])). Shape: (N, 1, H, W)."""

    def __init__(self, kernel: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel, padding=kernel // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return torch.sigmoid(self.conv(pooled))


class CBAM(nn.Module):
    """Channel then spatial attention: F'' = M_s(F') * F', F' = M_c(F) * F."""

    def __init__(self, channels: int, reduction: int, kernel: int) -> None:
        super().__init__()
        self.channel = ChannelAttention(channels, reduction)
        self.spatial = SpatialAttention(kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x * self.channel(x)
        return x * self.spatial(x)


def add_coords(x: torch.Tensor) -> torch.Tensor:
    """Append x (right) and y (down) pixel-centre coordinates in [-1, 1]. (N, C, H, W) -> (N, C + 2, H, W)."""
    n, _, h, w = x.shape
    ys = (torch.arange(h, dtype=x.dtype, device=x.device) + 0.5) * (2.0 / h) - 1.0
    xs = (torch.arange(w, dtype=x.dtype, device=x.device) + 0.5) * (2.0 / w) - 1.0
    grid = torch.stack([xs.expand(h, w), ys[:, None].expand(h, w)]).expand(n, 2, h, w)
    return torch.cat([x, grid], dim=1)


class BasicBlock(nn.Module):
    """ResNet basic block with CBAM on the residual branch: relu(CBAM(conv-bn-relu-conv-bn(x)) + skip(x)).

    With `cfg.coords` the residual branch's first convolution also sees the coordinate channels:
    CBAM's spatial gate times a coordinate-carrying channel is then a soft, position-weighted
    objectness, whose average is what the centroid labels are (x_c = mean x over the mask).
    """

    def __init__(self, cin: int, cout: int, stride: int, cfg: EncoderConfig) -> None:
        super().__init__()
        self.coords = cfg.coords
        self.conv1 = nn.Conv2d(cin + 2 * cfg.coords, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.cbam = CBAM(cout, cfg.cbam_reduction, cfg.spatial_kernel)
        self.skip: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.skip = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(add_coords(x) if self.coords else x)))
        y = self.cbam(self.bn2(self.conv2(y)))
        return torch.relu(y + self.skip(x))


class SpatialSoftArgmax(nn.Module):
    """Per channel c: a_c = softmax_p(F_c(p) / T), keypoint (sum_p a_c(p) x_p, sum_p a_c(p) y_p), and
    the mean activation mean_p F_c(p); T is learnt. (N, C, H, W) -> (N, 3C), coordinates in [-1, 1].

    A channel that fires on the object alone has its keypoint at the object's centroid and its mean
    proportional to the object's area: the labels, up to the MLP's affine maps.
    """

    def __init__(self) -> None:
        super().__init__()
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, c, h, w = x.shape
        flat = x.flatten(2)  # (N, C, HW)
        attn = torch.softmax(flat / self.log_temperature.exp(), dim=-1)
        ys = (torch.arange(h, dtype=x.dtype, device=x.device) + 0.5) * (2.0 / h) - 1.0
        xs = (torch.arange(w, dtype=x.dtype, device=x.device) + 0.5) * (2.0 / w) - 1.0
        ex = (attn.view(n, c, h, w).sum(dim=2) * xs).sum(dim=-1)
        ey = (attn.view(n, c, h, w).sum(dim=3) * ys).sum(dim=-1)
        return torch.cat([ex, ey, flat.mean(dim=-1)], dim=1)


class VisionEncoder(nn.Module):
    """Head-camera image -> f in R^8, with the pretraining head f -> (delta, x_c, y_c).

    Args:
        cfg: the architecture.
    """

    MEAN = 0.5
    STD = 0.25

    def __init__(self, cfg: EncoderConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or EncoderConfig()
        c = cfg.channels
        self.stem = nn.Sequential(
            nn.Conv2d(3, c[0], 3, 2, 1, bias=False), nn.BatchNorm2d(c[0]), nn.ReLU(inplace=True)
        )
        blocks = []
        for cin, cout in zip(c[:-1], c[1:], strict=True):
            blocks.append(BasicBlock(cin, cout, 2, cfg))
            blocks += [BasicBlock(cout, cout, 1, cfg) for _ in range(cfg.blocks_per_stage - 1)]
        self.blocks = nn.Sequential(*blocks)
        if cfg.pooling == "keypoints":
            self.pool: nn.Module = SpatialSoftArgmax()
            pooled = 3 * c[-1]
        else:
            self.pool = nn.AdaptiveAvgPool2d(cfg.pool)
            pooled = c[-1] * cfg.pool**2
        self.mlp = nn.Sequential(
            nn.Flatten(),
            nn.Linear(pooled, cfg.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(cfg.hidden, cfg.feature_dim),
        )
        mask_head = cfg.target == "mask"
        self.head: nn.Module = nn.Linear(cfg.feature_dim, LABEL_DIM) if mask_head else nn.Identity()

    @staticmethod
    def check_images(images: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Validate a uint8 (N, H, W, 3) batch and return it as a tensor (no copy for tensors)."""
        if isinstance(images, np.ndarray):
            if images.dtype != np.uint8:
                raise TypeError(f"images must be uint8 (0-255), got dtype {images.dtype}")
            images = torch.from_numpy(np.ascontiguousarray(images))
        if not isinstance(images, torch.Tensor):
            raise TypeError(
                f"images must be a uint8 torch.Tensor or numpy array, got {type(images).__name__}"
            )
        if images.dtype != torch.uint8:
            raise TypeError(f"images must be uint8 (0-255), got dtype {images.dtype}")
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images must have shape (N, H, W, 3), got {tuple(images.shape)}")
        if images.shape[1] < 16 or images.shape[2] < 16:
            raise ValueError(f"images must be at least 16x16 pixels, got {tuple(images.shape[1:3])}")
        return images

    def forward(self, images: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Embed images. Input Shape: (N, H, W, 3) uint8. Output Shape: (N, feature_dim), float32."""
        x = self.check_images(images).to(self.stem[0].weight.device)
        x = x.permute(0, 3, 1, 2).float().div_(255.0).sub_(self.MEAN).div_(self.STD)
        return self.mlp(self.pool(self.blocks(self.stem(x))))

    def predict_targets(self, images: torch.Tensor | np.ndarray) -> torch.Tensor:
        """What pretraining regresses (`cfg.target`): (delta, x_c, y_c) through the head, or f itself.
        Shape: (N, 3) or (N, 8), float32."""
        return self.head(self(images))

    def predict_labels(self, images: torch.Tensor | np.ndarray) -> torch.Tensor:
        """(delta, x_c, y_c): the head's, or the first three entries of a geometric f. Shape: (N, 3)."""
        return self.predict_targets(images)[:, :LABEL_DIM]


def num_parameters(module: nn.Module) -> int:
    """Trainable parameter count."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def count_flops(model: VisionEncoder, height: int, width: int) -> int:
    """Floating-point operations of one forward pass on one image (a multiply-add counts 2),
    from `torch.utils.flop_counter` (convolutions and matrix products; elementwise ops excluded)."""
    from torch.utils.flop_counter import FlopCounterMode

    images = torch.zeros((1, height, width, 3), dtype=torch.uint8)
    was_training = model.training
    model.eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(images)
    model.train(was_training)
    return int(counter.get_total_flops())


def jsonable(value: Any) -> Any:
    """Dataclasses, tuples and paths as JSON-ready dicts, lists and strings."""
    if dataclasses.is_dataclass(value):
        return {k: jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def save_encoder(path: Path, model: VisionEncoder, meta: dict[str, Any] | None = None) -> Path:
    """Write `model` (weights, architecture, `meta` such as the image size and the resolved training
    config) to `path`, and the same metadata as JSON beside it (`<path>.json`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    info = {"version": CHECKPOINT_VERSION, "encoder": jsonable(model.cfg), "meta": jsonable(meta or {})}
    # fp32 weights; a buffer-free dict keeps the file small and loadable with weights_only=True.
    torch.save({"info": json.dumps(info), "state_dict": model.state_dict()}, path)
    path.with_suffix(path.suffix + ".json").write_text(json.dumps(info, indent=2) + "\n")
    return path


def load_encoder(path: Path, device: str = "cpu") -> tuple[VisionEncoder, dict[str, Any]]:
    """Read a checkpoint written by `save_encoder`. Returns (model in eval mode, its metadata)."""
    from dydex.checkpoints import load, require_keys

    blob = load(Path(path), "encoder checkpoint", weights_only=True, map_location=device)
    require_keys(blob, ("info", "state_dict"), path, "encoder checkpoint")
    info = json.loads(blob["info"])
    if info.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: checkpoint version {info.get('version')}, expected {CHECKPOINT_VERSION}")
    enc = info["encoder"]
    cfg = EncoderConfig(**{**enc, "channels": tuple(enc["channels"])})
    model = VisionEncoder(cfg).to(device)
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model, info["meta"]
