"""Labelled head-camera frames for pretraining: generated from env rollouts, or read from demos.

Rollouts (`generate_frames`). A `HandoverEnv` with its domain randomisation (object colour, the
per-episode background-noise flag) runs random arm actions around the hold pose; every
`segment_steps` control steps each env, with probability `toss_prob`, gets its object placed at a
random point of the head camera's view cone (image coordinates drawn in `view_margin`-widened
[0, 1]^2, depth in `depth_range`) with a random orientation and a random toss velocity, so that the
labels cover the whole image, some frames show the object in the hand, some partly or not at
all in view. The env's own failures reset envs as usual (a fresh grasp, fresh randomisation).
Every rendered frame keeps (image, mask labels, object index, the geometric source's f of the
frame's state).

A trained pair's own handovers (`generate_policy_frames`): the pair's mean actions drive its run's
env (randomisation on), and every `render_every`-th control step is rendered and labelled the same
way, so that the frames show the states an RGB policy acting like that pair meets: the object in
the thrower's hand during the wind-up, in flight, and settling in the catcher's.

Demonstrations (`read_demo_frames`). The demos dataset stores per-step head-camera RGB and object
masks per episode; the keys are configurable (see `DemoKeys`), masks are nonzero on the object.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dydex.assets.objects import resolve_objects
from dydex.envs.features import FEATURE_DIM
from dydex.sim.batch_render import RenderConfig
from dydex.vision.camera import HeadCamera
from dydex.vision.labels import mask_labels


@dataclass(frozen=True)
class RolloutDataConfig:
    """Frames from env rollouts with objects tossed through the head camera's view."""

    envs_per_object: int = 6
    """Parallel envs per object."""
    steps: int = 120
    """Rendered frames per env."""
    render_every: int = 2
    """Control steps per rendered frame (physics is cheap beside a render: fewer, less alike frames)."""
    segment_steps: int = 8
    """Control steps between re-placements (0.13 s at 60 Hz)."""
    toss_prob: float = 0.75
    """Probability per env and segment that its object is placed and tossed in view."""
    view_margin: float = 0.1
    """Placement image coordinates are drawn in [-margin, 1 + margin] (some land out of view)."""
    depth_range: tuple[float, float] = (0.3, 1.3)
    """Placement distance from the camera along its axis, metres."""
    toss_speed: float = 1.0
    """Std of each component of the toss velocity (m/s, world frame); angular 5x in rad/s."""
    action_std: float = 0.3
    """Std of the random arm actions (normalised units) around the hold action; hands hold."""
    randomization: bool = True
    """Use the env's domain randomisation (colour, background noise, physics)."""
    num_threads: int = 1
    """Physics threads."""

    def __post_init__(self) -> None:
        for name in ("envs_per_object", "steps", "render_every", "segment_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"RolloutDataConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.toss_prob <= 1.0:
            raise ValueError(f"RolloutDataConfig.toss_prob must be in [0, 1], got {self.toss_prob}")
        lo, hi = self.depth_range
        if not 0.05 < lo <= hi:
            raise ValueError(
                f"RolloutDataConfig.depth_range must satisfy 0.05 < low <= high m, got {self.depth_range}"
            )
        if self.view_margin < 0 or self.toss_speed < 0 or self.action_std < 0:
            raise ValueError("RolloutDataConfig.view_margin, toss_speed and action_std must be >= 0")


@dataclass
class Frames:
    """Labelled frames. M frames of H x W pixels."""

    images: np.ndarray
    """Head-camera RGB. Shape: (M, H, W, 3), uint8."""
    labels: np.ndarray
    """(delta, x_c, y_c) from the object mask (see `labels.mask_labels`). Shape: (M, 3), float32."""
    object_index: np.ndarray
    """Index into `object_names`. Shape: (M,), int64."""
    object_names: list[str]
    """Names of the objects the indices refer to."""
    features: np.ndarray | None = None
    """The geometric source's f of each frame's state (`envs.features`), the encoder's "geometric"
    target; None where the frames come without their states (demos). Shape: (M, 8), float32."""

    def __len__(self) -> int:
        return len(self.labels)

    def targets(self, target: str) -> np.ndarray:
        """What an encoder pretrained on `target` ("mask" or "geometric") regresses. Shape: (M, 3 or 8)."""
        if target == "mask":
            return self.labels
        if target != "geometric":
            raise ValueError(f"target must be 'mask' or 'geometric', got {target!r}")
        if self.features is None:
            raise ValueError(
                "the geometric target needs each frame's geometric features, which env rollouts give "
                "and a demos dataset does not: pretrain on rollouts, or with --encoder.target mask"
            )
        return self.features

    def select(self, rows: np.ndarray) -> Frames:
        features = None if self.features is None else self.features[rows]
        rows_of = (self.images[rows], self.labels[rows], self.object_index[rows])
        return Frames(*rows_of, self.object_names, features)

    @staticmethod
    def concat(parts: list[Frames]) -> Frames:
        """Join frame sets; object indices are remapped onto the union of names (order of first use)."""
        names: list[str] = []
        for p in parts:
            names += [n for n in p.object_names if n not in names]
        idx = [np.array([names.index(n) for n in p.object_names])[p.object_index] for p in parts]
        features = None
        if all(p.features is not None for p in parts):
            features = np.concatenate([p.features for p in parts])
        return Frames(
            np.concatenate([p.images for p in parts]),
            np.concatenate([p.labels for p in parts]),
            np.concatenate(idx).astype(np.int64),
            names,
            features,
        )


def _random_quat(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def place_in_view(env, rng: np.random.Generator, env_ids: np.ndarray, cfg: RolloutDataConfig) -> None:
    """Put the objects of `env_ids` at random points of the head camera's view, tossed.

    A point at normalised image (x, y) and depth d along the optical axis is, in the camera frame
    (MuJoCo cameras look along -z, y up), d * (u a / f, v / f, -1) with u = 2x - 1, v = 1 - 2y,
    f = 1 / tan(fovy / 2) and a the aspect ratio (the inverse of `features.project`).
    """
    if len(env_ids) == 0:
        return
    cam_pos, cam_mat = env.camera_pos[env_ids], env.camera_mat[env_ids]
    focal, aspect = env.geometric_features.focal, env.geometric_features.aspect
    n = len(env_ids)
    xy = rng.uniform(-cfg.view_margin, 1.0 + cfg.view_margin, size=(n, 2))
    depth = rng.uniform(*cfg.depth_range, size=n)
    local = np.stack([(2 * xy[:, 0] - 1) * aspect / focal, (1 - 2 * xy[:, 1]) / focal, -np.ones(n)], axis=1)
    pos = cam_pos + depth[:, None] * np.einsum("nij,nj->ni", cam_mat, local)
    quat = _random_quat(rng, n)
    vel = rng.normal(0.0, cfg.toss_speed, size=(n, 3))
    ang = rng.normal(0.0, 5.0 * cfg.toss_speed, size=(n, 3))
    slot = np.full(env.num_envs, -1, dtype=np.int64)
    slot[env_ids] = np.arange(n)
    qadr, vadr = env.object_indices.qpos, env.object_indices.qvel
    for g in env.groups:
        local_ids = np.flatnonzero(slot[g.env_ids] >= 0)
        if local_ids.size == 0:
            continue
        rows = slot[g.env_ids[local_ids]]
        g.sim.qpos[local_ids, qadr : qadr + 3] = pos[rows]
        g.sim.qpos[local_ids, qadr + 3 : qadr + 7] = quat[rows]
        g.sim.qvel[local_ids, vadr : vadr + 3] = vel[rows]
        g.sim.qvel[local_ids, vadr + 3 : vadr + 6] = ang[rows]
        g.sim.forward(local_ids)


@dataclass(frozen=True)
class PolicyFramesConfig:
    """Frames of a trained pair's own handovers, added to the rollout frames (off without a checkpoint)."""

    checkpoint: Path | None = None
    """The pair (a run directory or committed checkpoint, as `dydex eval --checkpoint`) whose mean
    actions drive the rollouts, in its run's env; None: no such frames."""
    envs_per_object: int = 18
    """Parallel envs per object."""
    steps: int = 60
    """Rendered frames per env."""
    render_every: int = 3
    """Control steps per rendered frame (3: 60 frames span one 3 s episode)."""
    num_threads: int = 1
    """Physics threads."""

    def __post_init__(self) -> None:
        for name in ("envs_per_object", "steps", "render_every", "num_threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"PolicyFramesConfig.{name} must be >= 1, got {getattr(self, name)}")


def _record(
    env, resolution: int, steps: int, every: int, advance: Callable[[], None], desc: str, progress: bool
) -> Frames:
    """Render and label `env` every `every` calls of `advance` (one control step each),
    `steps` times. Returns steps x num_envs frames in step-major order."""
    camera = HeadCamera(env, RenderConfig(width=resolution, height=resolution, camera=env.scene.robot.camera))
    try:
        n = env.num_envs
        images = np.empty((steps, n, resolution, resolution, 3), dtype=np.uint8)
        labels = np.empty((steps, n, 3), dtype=np.float32)
        features = np.empty((steps, n, FEATURE_DIM), dtype=np.float32)
        ticks = range(steps)
        if progress:
            from tqdm import tqdm

            ticks = tqdm(ticks, desc=desc, unit="step", leave=False)
        for t in ticks:
            for _ in range(every):
                advance()
            rgb, mask = camera.render(env)
            images[t] = rgb
            labels[t] = mask_labels(mask)
            features[t] = env.geometric_features(env)
    finally:
        camera.close()
    names = [o.name for o in env.objects]
    return Frames(
        images.reshape(-1, resolution, resolution, 3),
        labels.reshape(-1, 3),
        np.tile(env.object_index, steps),
        names,
        features.reshape(-1, FEATURE_DIM),
    )


def generate_frames(
    objects: str,
    cfg: RolloutDataConfig,
    resolution: int,
    seed: int,
    progress: bool = False,
) -> Frames:
    """Roll out the env on `objects` and label every rendered frame.

    Args:
        objects: an object selection (`assets.objects.resolve_objects`).
        cfg: rollout options.
        resolution: square image side, pixels.
        seed: seeds the env and the placements.
        progress: show a progress bar.
    Returns:
        cfg.steps x envs frames, in step-major order.
    """
    from dydex.envs import EnvConfig, HandoverEnv, RandomizationConfig
    from dydex.envs.handover import AGENTS

    names = [o.name for o in resolve_objects(objects)]
    env_cfg = EnvConfig(
        num_envs=cfg.envs_per_object * len(names),
        objects=",".join(names),
        num_threads=cfg.num_threads,
        feature_source="none",
        randomization=RandomizationConfig(enabled=cfg.randomization),
    )
    env = HandoverEnv(env_cfg, seed=seed)
    rng = np.random.default_rng(seed + 7_919)
    try:
        env.reset(seed=seed)
        hold, n, control_step = env.hold_action(), env.num_envs, 0

        def advance() -> None:
            nonlocal control_step
            actions = {}
            for a in AGENTS:
                act = hold[a].copy()
                act[:, :7] += rng.normal(0.0, cfg.action_std, size=(n, 7))
                actions[a] = np.clip(act, -1.0, 1.0)
            env.step(actions)
            # Placed after the step, so that a frame can show it out of view (the next step's
            # out-of-view failure then resets that env).
            if control_step % cfg.segment_steps == 0:
                place_in_view(env, rng, np.flatnonzero(rng.random(n) < cfg.toss_prob), cfg)
            control_step += 1

        desc = f"frames {objects} @ {resolution}px"
        return _record(env, resolution, cfg.steps, cfg.render_every, advance, desc, progress)
    finally:
        env.close()


def generate_policy_frames(
    objects: str, cfg: PolicyFramesConfig, resolution: int, seed: int, progress: bool = False
) -> Frames:
    """Let the pair of `cfg.checkpoint` hand `objects` over (its means, its run's env with
    randomisation on, episodes restarting as they end) and label every rendered frame.

    Returns cfg.steps x envs frames, in step-major order.
    """
    from dydex.envs import HandoverEnv
    from dydex.eval.evaluate import PolicyPair, run_env_config

    if cfg.checkpoint is None:
        raise ValueError("PolicyFramesConfig.checkpoint is None: name the pair whose handovers to render")
    names = [o.name for o in resolve_objects(objects)]
    env_cfg = run_env_config(
        Path(cfg.checkpoint),
        num_envs=cfg.envs_per_object * len(names),
        objects=",".join(names),
        num_threads=cfg.num_threads,
    )
    env = HandoverEnv(env_cfg, seed=seed)
    try:
        pair = PolicyPair(Path(cfg.checkpoint), env)
        obs = env.reset(seed=seed)

        def advance() -> None:
            nonlocal obs
            obs = env.step(pair.act(env, obs)[0])[0]

        desc = f"policy frames {objects} @ {resolution}px"
        return _record(env, resolution, cfg.steps, cfg.render_every, advance, desc, progress)
    finally:
        env.close()


@dataclass(frozen=True)
class DemoKeys:
    """Where the demos HDF5 keeps head-camera frames (robomimic layout: /data/<episode>/obs/...)."""

    episodes: str = "data"
    """Group holding one subgroup per episode."""
    rgb: str = "obs/head_rgb"
    """Per-step RGB, (T, H, W, 3) uint8, relative to an episode."""
    mask: str = "obs/head_mask"
    """Per-step object mask, (T, H, W), nonzero on the object."""
    object_attr: str = "object"
    """Episode attribute naming the object."""


DEMO_PARTS = ("all", "fit", "held_out")


def read_demo_frames(
    path: Path,
    keys: DemoKeys | None = None,
    objects: list[str] | None = None,
    part: str = "all",
    held_out_every: int = 5,
) -> Frames:
    """Labelled frames from a demonstrations file, optionally only for the named objects.

    part: "all" episodes, or split per object by episode order: every `held_out_every`-th
    episode of an object (its 1st, 6th, ...) is "held_out", the others "fit".
    """
    import h5py

    if part not in DEMO_PARTS:
        raise ValueError(f"part must be one of {DEMO_PARTS}, got {part!r}")
    keys = keys or DemoKeys()
    images, labels, index, names = [], [], [], []
    seen: dict[str, int] = {}
    with h5py.File(path, "r") as f:
        if keys.episodes not in f:
            raise KeyError(f"{path}: no group {keys.episodes!r} (DemoKeys.episodes)")
        for ep_name, ep in f[keys.episodes].items():
            name = ep.attrs.get(keys.object_attr, "unknown")
            name = name.decode() if isinstance(name, bytes) else str(name)
            k = seen.get(name, 0)
            seen[name] = k + 1
            if part != "all" and (k % held_out_every == 0) != (part == "held_out"):
                continue
            for key in (keys.rgb, keys.mask):
                if key not in ep:
                    raise KeyError(f"{path}: episode {ep_name!r} has no {key!r} (see DemoKeys)")
            if objects is not None and name not in objects:
                continue
            if name not in names:
                names.append(name)
            rgb = np.asarray(ep[keys.rgb], dtype=np.uint8)
            mask = np.asarray(ep[keys.mask]) != 0
            images.append(rgb)
            labels.append(mask_labels(mask).astype(np.float32))
            index.append(np.full(len(rgb), names.index(name), dtype=np.int64))
    if not images:
        raise ValueError(f"{path}: no episodes for objects {objects}")
    return Frames(np.concatenate(images), np.concatenate(labels), np.concatenate(index), names)
