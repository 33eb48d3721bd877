"""Two-view frames of rollouts (external camera | head camera) for MP4 videos and PNG strips.

Each frame shows one env as the policy's world looks at that control step: on the left the scene
from the external camera, on the right the head camera (what the RGB policy sees, rendered larger
and without the target marker). The env's randomised colours are rendered (each env's own model).
"""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import mujoco
import numpy as np

from dydex.sim.render import HEAD_CAMERA_GROUPS, FrameRenderer


class TwoViewCamera:
    """Render two-view frames of chosen envs of a `HandoverEnv`.

    Args:
        env: the env.
        env_ids: the envs to film.
        height: frame height in pixels; the external view is 4:3, the head view square.
    """

    def __init__(self, env, env_ids: list[int], height: int = 240) -> None:
        if height < 32:
            raise ValueError(f"height must be >= 32 pixels, got {height}")
        self.env = env
        self.env_ids = [int(i) for i in env_ids]
        self.height = int(height)
        self._where: dict[int, tuple] = {}
        for i in self.env_ids:
            if not 0 <= i < env.num_envs:
                raise ValueError(f"env_ids must lie in [0, {env.num_envs}), got {i}")
            self._where[i] = env.groups.locate(i)
        self._renderers: dict[int, tuple[FrameRenderer, FrameRenderer, mujoco.MjModel]] = {}

    def _renderers_for(self, group) -> tuple[FrameRenderer, FrameRenderer, mujoco.MjModel]:
        key = id(group)
        if key not in self._renderers:
            model = group.sim.get_model(0)
            width = self.height * 4 // 3
            self._renderers[key] = (
                FrameRenderer(model, width, self.height),
                FrameRenderer(model, self.height, self.height),
                model,
            )
        return self._renderers[key]

    def frame(self, env_id: int) -> np.ndarray:
        """The current two-view frame of one env. Shape: (height, 4/3 height + 4 + height, 3) uint8."""
        group, local = self._where[env_id]
        ext, head, model = self._renderers_for(group)
        group.sim.get_model(local, out=model)  # this env's randomised colours and sizes
        data = group.sim.get_data(local)
        a = ext.rgb(data, "external")
        b = head.rgb(data, self.env.scene.robot.camera, groups=HEAD_CAMERA_GROUPS)
        gap = np.full((self.height, 4, 3), 255, dtype=np.uint8)
        return np.concatenate([a, gap, b], axis=1)

    def frames(self) -> dict[int, np.ndarray]:
        """The current frame of every filmed env."""
        return {i: self.frame(i) for i in self.env_ids}

    def close(self) -> None:
        for ext, head, _ in self._renderers.values():
            ext.close()
            head.close()
        self._renderers = {}


def write_mp4(frames: list[np.ndarray], path: Path, fps: int = 30) -> Path:
    """Write frames (each (H, W, 3) uint8, equal sizes) as an H.264 MP4."""
    if not frames:
        raise ValueError("write_mp4 needs at least one frame")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Even sizes for yuv420p; macro_block_size=1 keeps the frames as they are.
    h, w = frames[0].shape[:2]
    frames = [f[: h - h % 2, : w - w % 2] for f in frames]
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1, quality=7) as writer:
        for f in frames:
            writer.append_data(f)
    return path


def strip(frames: list[np.ndarray], count: int = 6, split: int | None = None) -> np.ndarray:
    """`count` frames evenly spread over an episode, left to right in time.

    Each column is one two-view frame of `TwoViewCamera`, its external view on top of its head view
    (split at column `split` of the frame; default: the frame's white 4-pixel gap).
    """
    if not frames:
        raise ValueError("strip needs at least one frame")
    picks = np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int)
    h, w = frames[0].shape[:2]
    if split is None:
        split = h * 4 // 3  # TwoViewCamera: external (4/3 h wide), 4-pixel gap, head (h wide)
    columns = []
    for k in picks:
        external, head = frames[k][:, :split], frames[k][:, split + 4 :]
        pad = external.shape[1] - head.shape[1]
        head = np.pad(head, ((0, 0), (pad // 2, pad - pad // 2), (0, 0)), constant_values=255)
        gap = np.full((4, external.shape[1], 3), 255, dtype=np.uint8)
        columns.append(np.concatenate([external, gap, head], axis=0))
        columns.append(np.full((columns[-1].shape[0], 4, 3), 255, dtype=np.uint8))
    return np.concatenate(columns[:-1], axis=1)
