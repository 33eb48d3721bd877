"""`dydex demos record`: run a thrower (scripted or teleoperated) with the catcher holding still and
write every episode to a demonstration file (`dataset.py`).

Example:
    dydex demos record --source scripted --episodes 90 --out out/demos.h5
    dydex demos record --source teleop --episodes 5 --out out/teleop.h5   # needs a screen

Per step the file gets the thrower's action and the observation it acted on (q_throw, p_target),
the object's position, the thrower's palm position and, with `render`, the head-camera image and
the object's segmentation mask (rendered offline per env: demos are not a hot path).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np

from dydex.demos.dataset import DemoWriter
from dydex.demos.evaluate import make_env, run_episodes
from dydex.demos.scripted import ScriptedThrower, ScriptedThrowerConfig
from dydex.envs.handover import HandoverEnv
from dydex.serialize import to_jsonable
from dydex.sim.render import HEAD_CAMERA_GROUPS, FrameRenderer


@dataclass
class RecordConfig:
    """Record demonstrations of the thrower (the catcher holds still)."""

    source: Literal["scripted", "teleop"] = "scripted"
    """Who throws: the scripted human-like thrower, or a person through the keyboard viewer."""
    episodes: int = 9
    """Episodes to record (scripted: spread evenly over the objects, rounded up)."""
    out: Path = Path("out/demos.h5")
    """Output HDF5 file."""
    objects: str = "train"
    """Objects: "train", "unseen", a name, comma-separated names, or a user-object file."""
    num_envs: int = 9
    """Parallel envs for the scripted source (teleop always uses one)."""
    seed: int = 0
    """Seed of the env (targets, randomisation) and of the thrower's variability."""
    image_size: int = 96
    """Head-camera image side, pixels."""
    render: bool = True
    """Store head-camera images and segmentation masks (False: low-dimensional fields only)."""
    randomize: bool = False
    """Domain randomisation on while recording (object colour and mass, gains, noise, ...)."""
    num_threads: int = 0
    """Simulation threads (0: one per CPU)."""
    episode_length_s: float = 3.0
    """Episode length, seconds (the paper's 3 s; shorter only for quick checks)."""
    overwrite: bool = False
    """Replace an existing output file."""
    thrower: ScriptedThrowerConfig = field(default_factory=ScriptedThrowerConfig)
    """The scripted thrower (source scripted)."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"RecordConfig.seed must be >= 0, got {self.seed}")
        if self.episodes < 1:
            raise ValueError(f"RecordConfig.episodes must be >= 1, got {self.episodes}")
        if self.num_envs < 1:
            raise ValueError(f"RecordConfig.num_envs must be >= 1, got {self.num_envs}")
        if not 16 <= self.image_size <= 512:
            raise ValueError(f"RecordConfig.image_size must be in [16, 512] pixels, got {self.image_size}")


class HeadCamera:
    """Head-camera RGB and object masks of every env, one renderer per object model.

    Images show each env's randomised colours (per-env `geom_rgba`, when randomised).
    """

    def __init__(self, env: HandoverEnv, size: int) -> None:
        self.env = env
        self._views = []
        for g in env.groups:
            model = g.sim.get_model(0)
            self._views.append((g, model, FrameRenderer(model, size, size), mujoco.MjData(model)))
        self._camera = env.scene.robot.camera
        self._object_geom = env.scene.model.geom(env.scene.object_geom).id

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB, Shape: (num_envs, H, W, 3) uint8; object mask, Shape: (num_envs, H, W) bool."""
        images, masks = [], {}
        out_rgb: dict[int, np.ndarray] = {}
        for g, model, renderer, data in self._views:
            rgba = g.sim.expanded("geom_rgba")
            for i, e in enumerate(g.env_ids):
                if rgba is not None:
                    model.geom_rgba[:] = rgba[i]
                g.sim.get_data(int(i), forward=False, out=data)  # persistent batch: kinematics are current
                out_rgb[int(e)] = renderer.rgb(data, self._camera, groups=HEAD_CAMERA_GROUPS)
                masks[int(e)] = (
                    renderer.segmentation(data, self._camera, groups=HEAD_CAMERA_GROUPS) == self._object_geom
                )
        images = np.stack([out_rgb[e] for e in range(self.env.num_envs)])
        return images, np.stack([masks[e] for e in range(self.env.num_envs)])

    def close(self) -> None:
        for _, _, renderer, _ in self._views:
            renderer.close()


def frame_fn(camera: HeadCamera | None, label=None):
    """The per-step frame recorder for `run_episodes`: the dataset's fields for every env.

    `label()`, if given, returns the action to record instead of the executed one (the scripted
    thrower's clean action when it is disturbed, see `ScriptedThrowerConfig.action_noise`).
    """

    def frame(env: HandoverEnv, obs: dict, action: np.ndarray) -> dict:
        thrower = env.layout.obs["thrower"]
        out = {
            "action": action if label is None else label(),
            "q_throw": thrower.read(obs["thrower"], "q"),
            "p_target": thrower.read(obs["thrower"], "p_target"),
            "p_obj": env.object_pos,
            "p_hand": env.palm_pos("thrower"),
        }
        if camera is not None:
            out["image"], out["mask"] = camera.render()
        return out

    return frame


def write_episodes(writer: DemoWriter, episodes, source: str, seed: int) -> None:
    """Save finished `Episode`s with their outcome and throw distances."""
    for ep in episodes:
        buffer = writer.new_episode()
        for t in range(ep.length):
            buffer.add_frame({k: v[t] for k, v in ep.frames.items()})
        extras = {k: float(v) for k, v in ep.extras.items() if np.isscalar(v)}
        writer.save_episode(buffer, object=ep.object, source=source, seed=seed, outcome=ep.outcome, **extras)


def env_summary(env: HandoverEnv) -> dict:
    return to_jsonable(env.cfg)


def record(cfg: RecordConfig) -> Path:
    """Record `cfg.episodes` episodes into `cfg.out`; returns the file's path."""
    if cfg.source == "teleop":
        return record_teleop(cfg)
    env = make_env(cfg.objects, cfg.num_envs, cfg.randomize, cfg.num_threads, cfg.seed, cfg.episode_length_s)
    per_object = -(-cfg.episodes // len(env.objects))
    camera = HeadCamera(env, cfg.image_size) if cfg.render else None
    writer = DemoWriter.create(
        cfg.out,
        {"env": env_summary(env), "record": to_jsonable(cfg)},
        image_size=cfg.image_size if cfg.render else None,
        fps=1.0 / env.step_dt,
        overwrite=cfg.overwrite,
    )
    thrower = ScriptedThrower(env, cfg.thrower, seed=cfg.seed)
    # Each episode is written as soon as it finishes: a killed recording keeps all finished ones.
    try:
        run_episodes(
            env,
            lambda env, obs: thrower.act(),
            per_object,
            cfg.seed,
            frame_fn=frame_fn(camera, label=lambda: thrower.label),
            progress=True,
            on_episode=lambda ep: write_episodes(writer, [ep], "scripted", cfg.seed),
        )
    finally:
        if camera is not None:
            camera.close()
    return writer.finalize()


def record_teleop(cfg: RecordConfig) -> Path:
    """`demos record --source teleop`: the keyboard through MuJoCo's viewer, in real time."""
    import time

    import mujoco.viewer

    from dydex.demos.teleop import KeyboardDevice, run_teleop

    env = make_env(cfg.objects, 1, cfg.randomize, cfg.num_threads, cfg.seed, cfg.episode_length_s)
    device = KeyboardDevice()
    g = env.groups[0]
    model = g.sim.get_model(0)
    data = mujoco.MjData(model)
    camera = HeadCamera(env, cfg.image_size) if cfg.render else None
    writer = DemoWriter.create(
        cfg.out,
        {"env": env_summary(env), "record": {"source": "teleop", "objects": cfg.objects}},
        image_size=cfg.image_size if cfg.render else None,
        fps=1.0 / env.step_dt,
        overwrite=cfg.overwrite,
    )
    with mujoco.viewer.launch_passive(model, data, key_callback=device.key_callback) as viewer:
        clock = [time.perf_counter()]

        def sync() -> None:
            g.sim.get_data(0, forward=False, out=data)
            viewer.sync()
            clock[0] += env.step_dt  # real time: one control step per 1/60 s
            time.sleep(max(0.0, clock[0] - time.perf_counter()))
            if not viewer.is_running():
                device.stop()

        run_teleop(
            env,
            device,
            cfg.episodes,
            cfg.seed,
            frame_fn=frame_fn(camera),
            on_episode=lambda ep: write_episodes(writer, [ep], "teleop", cfg.seed),
            on_step=sync,
        )
    if camera is not None:
        camera.close()
    return writer.finalize()
