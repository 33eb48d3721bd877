"""Demonstration datasets: one versioned HDF5 schema, a crash-safe writer, a torch reader, a summary.

Layout (schema "dydex-demos", `SCHEMA_VERSION`), one group per episode as in robomimic:

    /                       attrs: schema, schema_version, fps, image_size, env_config (JSON),
                                   num_episodes, finalized, created
    /episodes/ep_000000     attrs: object, source ("scripted" / "teleop"), seed, outcome, length,
                                   + any extra scalars (e.g. closest / aimed distance, metres)
        action    (T, 13) float32   thrower action a_t, normalised to [-1, 1] (Eq. 1)
        q_throw   (T, 13) float32   7 arm + 6 actuated hand joint angles, radians (Eq. 2)
        p_target  (T, 3)  float32   catch point, world frame, metres
        p_obj     (T, 3)  float32   object position, world frame, metres
        p_hand    (T, 3)  float32   thrower palm position, world frame, metres
        image     (T, H, W, 3) uint8   head-camera RGB        (optional: files recorded with render)
        mask      (T, H, W)    uint8   1 on the object's pixels (segmentation of `object_geom`)

Images are chunked one frame per chunk and gzip-compressed. Crash safety: an episode is written
whole when it ends and the file is flushed, so a writer killed mid-recording leaves every finished
episode readable (only the unfinished one is lost); `finalized` tells a complete file apart.
API in the style of lerobot: `DemoWriter.create / new_episode().add_frame / save_episode / finalize`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from dydex.serialize import to_jsonable

SCHEMA = "dydex-demos"
SCHEMA_VERSION = 1
SOURCES = ("scripted", "teleop")
LOW_DIM = {"action": 13, "q_throw": 13, "p_target": 3, "p_obj": 3, "p_hand": 3}
"""Low-dimensional per-step fields and their widths (all float32)."""
IMAGE_FIELDS = ("image", "mask")
REQUIRED_ATTRS = ("object", "source", "seed", "outcome", "length")


class DemoFileError(ValueError):
    """A file that is not a readable dydex demonstration file; the message names the problem."""


class EpisodeBuffer:
    """Frames of one episode, kept in memory until `DemoWriter.save_episode`."""

    def __init__(self) -> None:
        self.frames: list[dict[str, np.ndarray]] = []

    def add_frame(self, frame: dict[str, np.ndarray]) -> None:
        """Append one step: the `LOW_DIM` fields, plus `image` (H, W, 3) and `mask` (H, W) if rendered."""
        self.frames.append(frame)

    def __len__(self) -> int:
        return len(self.frames)


class DemoWriter:
    """Writes episodes to a new HDF5 file. Use `create`; call `finalize` (or use it as a context)."""

    def __init__(self, file, path: Path, image_size: int | None) -> None:
        self._file = file
        self.path = path
        self.image_size = image_size
        self.num_episodes = 0

    @classmethod
    def create(
        cls,
        path: str | Path,
        env_config: dict,
        image_size: int | None = 96,
        fps: float = 60.0,
        overwrite: bool = False,
    ) -> DemoWriter:
        """Create the file (its parent folders too). `image_size` None: no images are stored."""
        import h5py

        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True (--overwrite) to replace it")
        path.parent.mkdir(parents=True, exist_ok=True)
        f = h5py.File(path, "w")
        f.attrs.update(
            schema=SCHEMA,
            schema_version=SCHEMA_VERSION,
            fps=float(fps),
            image_size=int(image_size or 0),
            env_config=json.dumps(to_jsonable(env_config)),
            num_episodes=0,
            finalized=False,
            created=time.strftime("%Y-%m-%dT%H:%M:%S"),
        )
        f.create_group("episodes")
        f.flush()
        return cls(f, path, image_size)

    def new_episode(self) -> EpisodeBuffer:
        return EpisodeBuffer()

    def save_episode(self, buffer: EpisodeBuffer, **attrs) -> str:
        """Write a finished episode and flush the file. `attrs` must hold `REQUIRED_ATTRS` but
        `length`. Returns the episode's group name."""
        if len(buffer) == 0:
            raise ValueError("save_episode: the episode has no frames")
        missing = [k for k in REQUIRED_ATTRS if k != "length" and k not in attrs]
        if missing:
            raise ValueError(f"save_episode: missing episode attributes {missing}")
        if attrs["source"] not in SOURCES:
            raise ValueError(f"save_episode: source must be one of {SOURCES}, got {attrs['source']!r}")
        name = f"ep_{self.num_episodes:06d}"
        group = self._file["episodes"].create_group(name)
        for key, width in LOW_DIM.items():
            data = np.stack([np.asarray(f[key], dtype=np.float32).reshape(width) for f in buffer.frames])
            group.create_dataset(key, data=data)
        if self.image_size:
            s = self.image_size
            image = np.stack([np.asarray(f["image"], dtype=np.uint8) for f in buffer.frames])
            mask = np.stack([np.asarray(f["mask"]).astype(np.uint8) for f in buffer.frames])
            if image.shape[1:] != (s, s, 3) or mask.shape[1:] != (s, s):
                raise ValueError(
                    f"save_episode: images must be ({s}, {s}, 3) and masks ({s}, {s}), got "
                    f"{image.shape[1:]} and {mask.shape[1:]}"
                )
            group.create_dataset(
                "image", data=image, chunks=(1, s, s, 3), compression="gzip", compression_opts=4
            )
            group.create_dataset("mask", data=mask, chunks=(1, s, s), compression="gzip", compression_opts=4)
        group.attrs.update({k: v for k, v in attrs.items()})
        group.attrs["length"] = len(buffer)
        self.num_episodes += 1
        self._file.attrs["num_episodes"] = self.num_episodes
        self._file.flush()
        return name

    def finalize(self) -> Path:
        """Mark the file complete and close it."""
        if self._file.id.valid:
            self._file.attrs["finalized"] = True
            self._file.close()
        return self.path

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.finalize()


def open_demos(path: str | Path):
    """Open a demonstration file read-only after checking its schema. Returns an `h5py.File`.

    Raises `DemoFileError` naming the problem: not HDF5 (or truncated), not a dydex file, another
    schema version, or an episode whose datasets have the wrong shape or type.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no demonstration file at {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DemoFileError(f"{path} is not a readable HDF5 file (corrupt or truncated?): {err}") from err
    try:
        _check(f, path)
    except DemoFileError:
        f.close()
        raise
    return f


def _check(f, path: Path) -> None:
    if f.attrs.get("schema") != SCHEMA:
        raise DemoFileError(
            f"{path} is not a dydex demonstration file "
            f"(attribute 'schema' is {f.attrs.get('schema')!r}, expected {SCHEMA!r})"
        )
    version = int(f.attrs.get("schema_version", -1))
    if version != SCHEMA_VERSION:
        raise DemoFileError(f"{path} has schema_version {version}; this dydex reads version {SCHEMA_VERSION}")
    if "episodes" not in f:
        raise DemoFileError(f"{path} has no 'episodes' group")
    images = int(f.attrs.get("image_size", 0))
    for name, ep in f["episodes"].items():
        for attr in REQUIRED_ATTRS:
            if attr not in ep.attrs:
                raise DemoFileError(f"{path}: episode {name} lacks attribute {attr!r}")
        T = int(ep.attrs["length"])
        expected = {k: ((T, w), np.float32) for k, w in LOW_DIM.items()}
        if images:
            expected |= {"image": ((T, images, images, 3), np.uint8), "mask": ((T, images, images), np.uint8)}
        for key, (shape, dtype) in expected.items():
            if key not in ep:
                raise DemoFileError(f"{path}: episode {name} lacks dataset {key!r}")
            if ep[key].shape != shape or ep[key].dtype != dtype:
                raise DemoFileError(
                    f"{path}: episode {name} dataset {key!r} is {ep[key].shape} {ep[key].dtype}, "
                    f"expected {shape} {np.dtype(dtype)}"
                )


def o_star(q_throw: np.ndarray, p_target: np.ndarray, p_obj: np.ndarray) -> np.ndarray:
    """The human policy's input o* = (q_throw 13, p_target 3, p_obj 3) (§III-B). Shape: (..., 19)."""
    return np.concatenate([q_throw, p_target, p_obj], axis=-1)


class DemoDataset:
    """A torch `Dataset` over the steps of a demonstration file.

    Item i is a dict of tensors: `action` (13,), `q_throw` (13,), `p_target` (3,), `p_obj` (3,),
    `p_hand` (3,), `o_star` (19,) float32, `episode` and `step` (int64), and with `images=True`
    `image` (H, W, 3) uint8 and `mask` (H, W) bool. Low-dimensional fields are loaded into memory at
    construction; images are read on access (the file is opened per process, so DataLoader
    workers can share a dataset).

    Args:
        path: the HDF5 file.
        images: also return image and mask (the file must hold them).
        episodes: which episodes (indices into the file's sorted episode names); None: all.
    """

    def __init__(self, path: str | Path, images: bool = False, episodes: list[int] | None = None) -> None:
        with open_demos(path) as f:
            names = sorted(f["episodes"])
            if episodes is not None:
                names = [names[i] for i in episodes]
            if images and not int(f.attrs["image_size"]):
                raise DemoFileError(f"{path} was recorded without images; use images=False")
            self.attrs = [dict(f["episodes"][n].attrs) for n in names]
            arrays = {k: [f["episodes"][n][k][()] for n in names] for k in LOW_DIM}
        self.path = Path(path)
        self.names = names
        self.images = images
        self.lengths = np.array([len(a) for a in arrays["action"]], dtype=np.int64)
        self.arrays = {
            k: np.concatenate(v) if v else np.zeros((0, LOW_DIM[k]), np.float32) for k, v in arrays.items()
        }
        self.arrays["o_star"] = o_star(self.arrays["q_throw"], self.arrays["p_target"], self.arrays["p_obj"])
        self.episode_index = np.repeat(np.arange(len(names)), self.lengths)
        starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.step_index = np.arange(len(self.episode_index)) - np.repeat(starts, self.lengths)
        self._file = None

    def __len__(self) -> int:
        return len(self.episode_index)

    def __getitem__(self, i: int) -> dict:
        import torch

        item = {k: torch.from_numpy(v[i]) for k, v in self.arrays.items()}
        item["episode"] = torch.tensor(self.episode_index[i])
        item["step"] = torch.tensor(self.step_index[i])
        if self.images:
            if self._file is None:
                import h5py

                self._file = h5py.File(self.path, "r")
            ep = self._file["episodes"][self.names[self.episode_index[i]]]
            t = int(self.step_index[i])
            item["image"] = torch.from_numpy(ep["image"][t])
            item["mask"] = torch.from_numpy(ep["mask"][t].astype(bool))
        return item

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_file"] = None  # h5py handles do not pickle (DataLoader workers reopen)
        return state


@dataclass
class DemosInfoConfig:
    """Summarise a demonstration file: episodes and steps per object and source, outcomes, sizes."""

    path: Annotated[Path, tyro.conf.Positional]
    """The HDF5 file (`dydex demos info FILE`)."""


def info(cfg: DemosInfoConfig) -> str:
    """A plain-text summary of a demonstration file."""
    with open_demos(cfg.path) as f:
        eps = f["episodes"]
        rows: dict[tuple[str, str], list[int]] = {}
        outcomes: dict[str, int] = {}
        stored = {}
        for name in eps:
            ep = eps[name]
            key = (str(ep.attrs["object"]), str(ep.attrs["source"]))
            rows.setdefault(key, []).append(int(ep.attrs["length"]))
            outcome = str(ep.attrs["outcome"])
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
            for k in ep:
                stored[k] = stored.get(k, 0) + ep[k].id.get_storage_size()
        state = "finalized" if f.attrs["finalized"] else "NOT finalized (recording interrupted?)"
        steps = sum(sum(v) for v in rows.values())
        lines = [
            f"{cfg.path}: schema {f.attrs['schema']} v{int(f.attrs['schema_version'])}, "
            f"{len(eps)} episodes, {steps} steps at {float(f.attrs['fps']):g} Hz, "
            f"images {int(f.attrs['image_size']) or 'none'}, {state}",
            f"file size {cfg.path.stat().st_size / 1e6:.2f} MB",
            "object       source    episodes  steps",
        ]
        for (obj, source), lengths in sorted(rows.items()):
            lines.append(f"{obj:12s} {source:9s} {len(lengths):8d}  {sum(lengths):5d}")
        lines.append("outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
        lines.append("stored: " + ", ".join(f"{k} {v / 1e6:.2f} MB" for k, v in sorted(stored.items())))
    return "\n".join(lines)
