"""The export manifest: everything a runtime needs besides the ONNX files, in one JSON document.

`OUT/manifest.json`, written by `dydex export`, read by `dydex.deploy.runtime.Runtime`:

    format              MANIFEST_FORMAT
    control             rate_hz, dt (s), physics_dt (s), decimation
    features            source ("rgb": images through encoder.onnx; "geometric" / "none": an
                        8-vector given with each step), dim, history (frames of f the catcher sees)
    camera              name, body, width, height, fovy_deg, fx, fy, cx, cy (pixels), pos / quat
                        in the body's frame
    agents[agent]       joints (observed, in order), arm_joints, hand_joints, arm_actuators,
                        hand_actuators, obs (part -> [start, stop]), obs_dim, action (arm, hand ->
                        [start, stop]), v_max (rad/s per arm joint), arm_range (rad, per arm joint
                        [lo, hi]), hand_range (rad, per hand actuator [lo, hi]), filter (weight w of
                        cmd_t = w a_t + (1 - w) cmd_{t-1}), hold_hand (rad: the grasp keyframe's targets)
    policies[name]      file, sha256, obs (the task agents whose observations it reads, concatenated),
                        actions (the task agents its action drives, concatenated), obs_dim, act_dim
    encoder             file, sha256, resolution, or null
    robot               file (MuJoCo binary model of the scene), sha256, static_bodies, bodies[agent]
    parity              the largest |onnxruntime - torch| the export measured per model
    sim_env             the run's EnvConfig (for `dydex deploy sim`, which drives that env)

Action scaling (Eq. 1), per agent from its normalised mean action a, clipped to [-1, 1]:
    arm  qdot_d = cmd * v_max,  cmd = w a_arm + (1 - w) cmd_prev  (the arm command filter)
    hand q_d = lo + (a_hand + 1) / 2 * (hi - lo)
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

MANIFEST_FORMAT = 1
MANIFEST = "manifest.json"
FEATURE_MODES = ("rgb", "geometric", "none")
"""Feature sources an export supports: rendered images, or an 8-vector per step from elsewhere."""


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class Manifest:
    """A read, checked manifest. `data` is the JSON document; the properties are what the runtime
    reads most, as arrays.

    Args:
        data: the parsed manifest.json.
        root: the folder holding it and the files it names.
    """

    def __init__(self, data: dict[str, Any], root: Path) -> None:
        self.data = data
        self.root = Path(root)
        where = f"{self.root / MANIFEST}"
        if data.get("format") != MANIFEST_FORMAT:
            raise ValueError(f"{where}: format must be {MANIFEST_FORMAT}, got {data.get('format')!r}")
        for key in ("control", "features", "agents", "policies", "robot"):
            if key not in data:
                raise ValueError(f"{where}: missing {key!r}: not written by `dydex export`")
        if self.feature_mode not in FEATURE_MODES:
            raise ValueError(
                f"{where}: features.source must be one of {FEATURE_MODES}, got {self.feature_mode!r}"
            )
        if self.feature_mode == "rgb" and not data.get("encoder"):
            raise ValueError(f"{where}: features.source 'rgb' needs an encoder entry")

    @property
    def agents(self) -> tuple[str, ...]:
        """The task's agents (the two arms), in action order."""
        return tuple(self.data["agents"])

    @property
    def dt(self) -> float:
        """Control period, seconds."""
        return float(self.data["control"]["dt"])

    @property
    def feature_mode(self) -> str:
        return str(self.data["features"]["source"])

    @property
    def feature_dim(self) -> int:
        return int(self.data["features"]["dim"])

    @property
    def history(self) -> int:
        return int(self.data["features"]["history"])

    def agent(self, agent: str) -> dict[str, Any]:
        return self.data["agents"][agent]

    def array(self, agent: str, key: str) -> np.ndarray:
        """A numeric entry of an agent (v_max, arm_range, hand_range, hold_hand) as float64."""
        return np.asarray(self.agent(agent)[key], dtype=np.float64)

    def num_joints(self, agent: str) -> int:
        return len(self.agent(agent)["joints"])

    def file(self, entry: dict[str, Any], check: bool = True) -> Path:
        """The path of a file entry (policy, encoder, robot); with `check`, its hash is verified."""
        path = self.root / entry["file"]
        if not path.is_file():
            raise FileNotFoundError(
                f"{self.root / MANIFEST}: names {entry['file']}, which is not in {self.root}"
            )
        if check and sha256(path) != entry["sha256"]:
            raise ValueError(
                f"{path}: sha256 differs from the manifest's (the file changed after export); export again"
            )
        return path


def read_manifest(folder: str | Path) -> Manifest:
    """The manifest of an export folder. Raises FileNotFoundError / ValueError naming what is wrong."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"deploy: no {MANIFEST} in {folder} (run `dydex export` first)")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(data).__name__}")
    return Manifest(data, folder)


def write_manifest(folder: Path, data: dict[str, Any]) -> Path:
    path = Path(folder) / MANIFEST
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path
