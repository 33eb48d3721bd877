"""A picture of what the encoder sees: head-camera frames over one throw, mask and centroids drawn.

The throw is scripted, not learnt: at the grasp keyframe the thrower's hand opens, the object is
lifted clear of the palm and given the ballistic velocity that reaches p_target after
`flight_time` seconds,
    v0 = (p_target - p0) / T - g T / 2,    g = (0, 0, -9.81) m/s^2,
and the env runs on with the hold action. Each panel shows one frame as the policy gets it, the
object mask's outline, the true centroid (from the mask) and the one the encoder's pretraining head
predicts.

Example:
    python -c "from dydex.vision.figure import ThrowGridConfig, throw_grid; throw_grid(ThrowGridConfig())"
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dydex.sim.batch_render import RenderConfig
from dydex.vision.camera import HeadCamera
from dydex.vision.encoder import load_encoder
from dydex.vision.labels import mask_labels
from dydex.vision.pretrain import DEFAULT_CHECKPOINT

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass
class ThrowGridConfig:
    """Grid of head-camera frames over one scripted throw."""

    checkpoint: Path = DEFAULT_CHECKPOINT
    """Encoder checkpoint (its resolution is used)."""
    object: str = "cube"
    """Object thrown."""
    out: Path = Path("docs/img/vision_throw_grid.png")
    """Output PNG."""
    frames: int = 12
    """Panels."""
    every: int = 3
    """Control steps between panels (1/60 s each)."""
    flight_time: float = 0.45
    """Seconds from release to p_target."""
    lift: float = 0.04
    """Metres the object is lifted along +z before release, clear of the fingers."""
    seed: int = 0
    """Env seed (p_target, colours)."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"ThrowGridConfig.seed must be >= 0, got {self.seed}")
        if self.frames < 1 or self.every < 1:
            raise ValueError(
                f"ThrowGridConfig.frames and every must be >= 1, got {self.frames}, {self.every}"
            )
        if not self.flight_time > 0:
            raise ValueError(f"ThrowGridConfig.flight_time must be > 0 s, got {self.flight_time}")


def throw_frames(cfg: ThrowGridConfig, resolution: int) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Render the throw. Returns images (F, H, W, 3) uint8, masks (F, H, W) bool, times (s)."""
    from dydex.envs import EnvConfig, HandoverEnv
    from dydex.envs.config import RandomizationConfig

    env_cfg = EnvConfig(
        num_envs=1,
        objects=cfg.object,
        num_threads=1,
        feature_source="none",
        randomization=RandomizationConfig(object_mass=False, joint_stiffness=False, joint_damping=False),
    )
    env = HandoverEnv(env_cfg, seed=cfg.seed)
    camera = HeadCamera(env, RenderConfig(width=resolution, height=resolution, camera=env.scene.robot.camera))
    try:
        env.reset(seed=cfg.seed)
        env.background_noise[:] = False  # the picture shows the scene; noise is in the dataset
        g = env.groups[0]
        qadr, vadr = env.object_indices.qpos, env.object_indices.qvel
        g.sim.qpos[0, qadr + 2] += cfg.lift
        p0 = g.sim.qpos[0, qadr : qadr + 3].copy()
        g.sim.qvel[0, vadr : vadr + 3] = (
            env.target[0] - p0
        ) / cfg.flight_time - GRAVITY * cfg.flight_time / 2
        g.sim.forward([0])
        action = env.hold_action()
        hand = env.indices["thrower"].hand
        action["thrower"][:, hand] = -1.0  # open the thrower's fingers
        images, masks, times = [], [], []
        for k in range(cfg.frames * cfg.every):
            if k % cfg.every == 0:
                rgb, mask = camera.render(env)
                images.append(rgb[0])
                masks.append(mask[0])
                times.append(k * env.step_dt)
            *_, info = env.step(action)
            if info["done"][0]:
                break
        return np.stack(images), np.stack(masks), times
    finally:
        camera.close()
        env.close()


def throw_grid(cfg: ThrowGridConfig) -> Path:
    """Draw the grid (mask outline, true centroid +, predicted x) and write it to `cfg.out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model, meta = load_encoder(cfg.checkpoint)
    res = int(meta["resolution"])
    images, masks, times = throw_frames(cfg, res)
    true = mask_labels(masks)
    with torch.no_grad():
        pred = model.predict_labels(images).numpy()
    cols = min(6, len(images))
    rows = (len(images) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.35 * rows + 0.4), dpi=110, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, img, mask, t, p, y in zip(axes.ravel(), images, masks, times, pred, true, strict=False):
        ax.imshow(img, interpolation="nearest")
        if mask.any():
            ax.contour(mask.astype(float), levels=[0.5], colors="yellow", linewidths=0.8)
            ax.plot(y[1] * res - 0.5, y[2] * res - 0.5, "+", color="lime", ms=9, mew=2)
        ax.plot(p[1] * res - 0.5, p[2] * res - 0.5, "x", color="red", ms=7, mew=2)
        ax.set_title(f"t={t:.2f}s  δ={y[0]:.3f}/{p[0]:.3f}", fontsize=7)
    fig.suptitle(
        f"{cfg.object}: head camera {res}x{res}; yellow: mask, +: true centroid, x: predicted (δ true/pred.)",
        fontsize=8,
    )
    fig.tight_layout()
    Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(cfg.out)
    plt.close(fig)
    return Path(cfg.out)
