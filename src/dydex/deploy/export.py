"""`dydex export`: a checkpoint's vision encoder and actors as ONNX, with `manifest.json` beside them.

    dydex export --checkpoint checkpoints/mappo_rgb --out out/export/mappo_rgb

Written to `--out`: one `<agent>.onnx` per learner agent (raw observation -> deterministic mean
action, the running observation normaliser baked in), `encoder.onnx` for an RGB policy (uint8
head-camera images (N, H, W, 3) -> f (N, 8), the input normalisation baked in), `robot.mjb` (the
compiled MuJoCo scene, for the runtime's kinematic self-collision check) and `manifest.json`
(`dydex.deploy.manifest`). Everything is read from the checkpoint's own config.json: its env's
layout, action filter, history and feature source; the robot's joints, limits and camera.

A `dydex merge` agent's inner layers are block-diagonal (one block per member): they are exported
as one batched product over the blocks (`grouped`), K times less work than the dense layer.

The export checks itself: onnxruntime and torch are run on random inputs of each model and the
largest difference is recorded (`parity` in the manifest); above `tolerance` it is an error.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from dydex.deploy.manifest import FEATURE_MODES, MANIFEST_FORMAT, sha256, write_manifest
from dydex.envs.layout import AGENTS
from dydex.serialize import to_jsonable

OPSET = 17


@dataclass
class ExportConfig:
    """Export a checkpoint's encoder and actors to ONNX, with a manifest for the runtime."""

    checkpoint: Path = Path("checkpoints/mappo_rgb")
    """A run directory (its checkpoint.pt) or a checkpoint file, with the run's config.json beside it."""
    out: Path = Path("out/export")
    """Folder for the ONNX files, robot.mjb and manifest.json (replaced if it holds an export)."""
    tolerance: float = 1e-4
    """Largest |onnxruntime - torch| allowed in the export's own check on random inputs."""
    check_samples: int = 64
    """Random inputs per model in that check."""

    def __post_init__(self) -> None:
        if not self.tolerance > 0:
            raise ValueError(f"ExportConfig.tolerance must be > 0, got {self.tolerance}")
        if self.check_samples < 1:
            raise ValueError(f"ExportConfig.check_samples must be >= 1, got {self.check_samples}")


def _export_onnx(module: torch.nn.Module, example: torch.Tensor, path: Path, names: tuple[str, str]) -> None:
    module.eval()
    # The encoder's input checks read shapes in Python: the trace warns that they become constants.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter: small, no onnxscript
        torch.onnx.export(
            module,
            (example,),
            str(path),
            dynamo=False,
            input_names=[names[0]],
            output_names=[names[1]],
            dynamic_axes={names[0]: {0: "batch"}, names[1]: {0: "batch"}},
            opset_version=OPSET,
        )


class BlockLinear(torch.nn.Module):
    """A block-diagonal linear layer as its K blocks: x (N, K in) -> (N, K out), one batched
    matrix product (the dense layer's output exactly, without its zero blocks' work)."""

    def __init__(self, blocks: torch.Tensor, bias: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("blocks", blocks.transpose(1, 2).contiguous())  # (K, in, out)
        self.register_buffer("bias", bias.detach().clone())
        self.k, self.inp = blocks.shape[0], blocks.shape[2]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[0]
        y = torch.matmul(x.reshape(n, self.k, self.inp).transpose(0, 1), self.blocks)  # (K, N, out)
        return y.transpose(0, 1).reshape(n, -1) + self.bias


def grouped(actor: torch.nn.Module, k: int) -> torch.nn.Module:
    """A copy of `actor` whose inner linear layers that are block-diagonal in `k` blocks (a merge
    of k members, `dydex merge`) are `BlockLinear`; the actor itself when k is 1."""
    import copy

    from dydex.checkpoints import diagonal_blocks

    if k <= 1:
        return actor
    actor = copy.deepcopy(actor)
    layers = [i for i, m in enumerate(actor.net) if isinstance(m, torch.nn.Linear)]
    for i in layers[1:-1]:
        blocks = diagonal_blocks(actor.net[i].weight.detach(), k)
        if blocks is not None:
            actor.net[i] = BlockLinear(blocks, actor.net[i].bias)
    return actor


def parity(module: torch.nn.Module, path: Path, inputs: np.ndarray) -> float:
    """Largest |onnxruntime(path)(inputs) - module(inputs)| over every output entry."""
    from dydex.deploy.runtime import session

    with torch.no_grad():
        ref = module(torch.as_tensor(inputs)).numpy()
    sess = session(path)
    got = sess.run(None, {sess.get_inputs()[0].name: inputs})[0]
    return float(np.max(np.abs(got.astype(np.float64) - ref.astype(np.float64))))


def view_mapping(view: Any, env: Any) -> dict[str, dict[str, list[str]]]:
    """How the learner's agents read the task's observations and drive its actions: per learner
    agent, the task agents whose observations it reads (concatenated in that order) and whose
    actions its action holds (concatenated). Found by probing the view with coded arrays, so any
    view that concatenates whole per-agent vectors (the task's own agents, the single-agent view)
    is described without knowing its class."""
    obs = {a: (1000.0 * (i + 1) + np.arange(env.layout.obs[a].dim))[None] for i, a in enumerate(AGENTS)}
    out: dict[str, dict[str, list[str]]] = {}
    for learner, o in view.agent_obs(obs).items():
        sources = _pieces(np.asarray(o)[0], {a: obs[a][0] for a in AGENTS}, f"observation of {learner!r}")
        out[learner] = {"obs": sources, "actions": []}
    dims = {a: int(np.prod(view.action_spaces[a].shape)) for a in out}
    codes = {a: (1000.0 * (i + 1) + np.arange(d))[None] / 1e4 for i, (a, d) in enumerate(dims.items())}
    task = view.task_actions(codes)
    for learner, code in codes.items():
        pieces = []
        for agent in AGENTS:
            if np.isin(task[agent][0], code[0]).all():
                pieces.append(agent)
        joined = np.concatenate([task[a][0] for a in pieces]) if pieces else np.zeros(0)
        if not np.array_equal(joined, code[0]):
            raise ValueError(
                f"export: the action of {learner!r} is not a concatenation of whole task actions"
            )
        out[learner]["actions"] = pieces
    return out


def _pieces(vector: np.ndarray, parts: dict[str, np.ndarray], what: str) -> list[str]:
    names, offset = [], 0
    while offset < len(vector):
        match = [a for a, p in parts.items() if np.array_equal(vector[offset : offset + len(p)], p)]
        if not match:
            raise ValueError(f"export: the {what} is not a concatenation of whole task observations")
        names.append(match[0])
        offset += len(parts[match[0]])
    return names


def _agent_entry(env: Any, model: Any, agent: str) -> dict[str, Any]:
    """The manifest's entry of one task agent: names, layout, scaling, limits, filter, hold."""
    side = env.scene.robot.agent(agent)
    idx = env.indices[agent]
    arm_range = model.jnt_range[[model.joint(j).id for j in side.arm_joints]]
    key_ctrl = model.key_ctrl[env.grasp_key][idx.actuators[idx.hand]]
    return {
        "joints": list(side.joints),
        "arm_joints": list(side.arm_joints),
        "hand_joints": list(side.hand_actuated_joints),
        "arm_actuators": list(side.arm_actuators),
        "hand_actuators": list(side.hand_actuators),
        "obs": {k: list(v) for k, v in env.layout.obs[agent].spans().items()},
        "obs_dim": env.layout.obs[agent].dim,
        "action": {k: list(v) for k, v in env.layout.action[agent].spans().items()},
        "v_max": idx.ctrl_hi[idx.arm].tolist(),
        "arm_range": arm_range.tolist(),
        "hand_range": np.stack([idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]], axis=1).tolist(),
        "filter": float(env.cfg.action_filter[AGENTS.index(agent)]),
        "hold_hand": key_ctrl.tolist(),
        "average_weight": float(env.cfg.average_weight),
        "average_trend": float(env.cfg.average_trend),
    }


def _camera_entry(model: Any, name: str, size: tuple[int, int]) -> dict[str, Any]:
    """Pinhole intrinsics of a MuJoCo camera (fovy vertical, square pixels) at `size` (width, height)."""
    cam = model.camera(name)
    width, height = size
    fy = 0.5 * height / math.tan(math.radians(float(cam.fovy[0])) / 2.0)
    return {
        "name": name,
        "body": model.body(int(cam.bodyid[0])).name,
        "width": width,
        "height": height,
        "fovy_deg": float(cam.fovy[0]),
        "fx": fy,
        "fy": fy,
        "cx": width / 2.0,
        "cy": height / 2.0,
        "pos": cam.pos.tolist(),
        "quat": cam.quat.tolist(),
    }


def export(cfg: ExportConfig) -> dict[str, Any]:
    """Write the export folder; return the manifest."""
    import mujoco

    from dydex.assets.objects import CATALOGUE, resolve_objects
    from dydex.envs.handover import HandoverEnv
    from dydex.eval.evaluate import checkpoint_file, load_algorithm, run_config, run_env_config
    from dydex.policies.ensemble import member_count

    file = checkpoint_file(cfg.checkpoint)
    run_env = run_env_config(file, randomization=False)
    mode = run_env.feature_source
    if mode not in FEATURE_MODES:
        raise ValueError(f"export: the run's feature_source must be one of {FEATURE_MODES}, got {mode!r}")
    first = resolve_objects(run_env.objects)[0].name
    env_cfg = dataclasses.replace(
        run_env, num_envs=1, objects=first if first in CATALOGUE else "cube", feature_source="none"
    )
    env = HandoverEnv(env_cfg)
    algorithm, view = load_algorithm(file, env)
    actors = getattr(algorithm.policy(), "actors", None)
    if not isinstance(actors, dict):
        raise ValueError(f"export: the {algorithm.name!r} learner's policy exposes no actors to export")
    model = env.scene.model
    out = Path(cfg.out)
    tmp = Path(tempfile.mkdtemp(prefix=".export_", dir=out.parent if out.parent.exists() else None))
    rng = np.random.default_rng(0)
    try:
        mapping = view_mapping(view, env)
        policies, checks = {}, {}
        config = run_config(file)
        for name, actor in actors.items():
            dim = int(actor.obs_norm.mean.numel())
            path = tmp / f"{name}.onnx"
            members = member_count(config, name)  # a merge's block-diagonal layers go out as blocks
            _export_onnx(grouped(actor, members), torch.zeros(1, dim), path, ("obs", "action"))
            # Inputs spread like observations: the normaliser's mean +- 3 of its standard deviations.
            mean, std = actor.obs_norm.mean.numpy(), np.sqrt(actor.obs_norm.var.numpy())
            probe = (mean + std * rng.uniform(-3, 3, (cfg.check_samples, dim))).astype(np.float32)
            checks[name] = parity(actor, path, probe)
            policies[name] = {
                "file": path.name,
                "sha256": sha256(path),
                **mapping[name],
                "obs_dim": dim,
                "act_dim": int(actor.log_std.numel()),
            }
        encoder, size = (
            None,
            tuple(int(v) for v in model.cam_resolution[model.camera(env.scene.robot.camera).id]),
        )
        if mode == "rgb":
            encoder, size, checks["encoder"] = _export_encoder(env_cfg, tmp, cfg.check_samples, rng)
        mujoco.mj_saveModel(model, str(tmp / "robot.mjb"), None)
        robot = env.scene.robot
        manifest = {
            "format": MANIFEST_FORMAT,
            "checkpoint": str(file),
            "algorithm": algorithm.name,
            "control": {
                "rate_hz": 1.0 / env.step_dt,
                "dt": env.step_dt,
                "physics_dt": env.physics_dt,
                "decimation": env.decimation,
            },
            "features": {
                "source": mode,
                "dim": env.layout.obs["thrower"].size("f"),
                "history": env.layout.history,
            },
            "camera": _camera_entry(model, robot.camera, size),
            "agents": {a: _agent_entry(env, model, a) for a in AGENTS},
            "policies": policies,
            "encoder": encoder,
            "robot": {
                "file": "robot.mjb",
                "sha256": sha256(tmp / "robot.mjb"),
                "static_bodies": list(robot.static_bodies),
                "bodies": {a: list(robot.agent(a).arm_bodies + robot.agent(a).hand_bodies) for a in AGENTS},
            },
            "parity": checks,
            # The run's env (target box, randomisation, episode length): `dydex deploy sim` drives it.
            "sim_env": to_jsonable(run_env),
        }
        worst = max(checks, key=checks.get)
        if checks[worst] > cfg.tolerance:
            raise ValueError(
                f"export: onnxruntime differs from torch by {checks[worst]:.3g} on {worst}, "
                f"allowed up to ExportConfig.tolerance = {cfg.tolerance}"
            )
        write_manifest(tmp, manifest)
        if out.exists():
            shutil.rmtree(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp.rename(out)
    finally:
        env.close()
        if tmp.exists():
            shutil.rmtree(tmp)
    return manifest


def _export_encoder(env_cfg: Any, folder: Path, samples: int, rng: np.random.Generator):
    """encoder.onnx from the encoder checkpoint the run's rgb source loads. Returns (manifest
    entry, image size (width, height), parity on random images)."""
    from dydex.checkpoints import locate
    from dydex.vision.encoder import load_encoder
    from dydex.vision.source import checkpoint_path

    path = locate(checkpoint_path(SimpleNamespace(cfg=env_cfg)), "encoder checkpoint")
    encoder, meta = load_encoder(path)
    res = int(meta["resolution"])
    onnx_path = folder / "encoder.onnx"
    _export_onnx(encoder, torch.zeros(1, res, res, 3, dtype=torch.uint8), onnx_path, ("image", "f"))
    images = rng.integers(0, 256, (min(samples, 16), res, res, 3), dtype=np.uint8)
    entry = {"file": onnx_path.name, "sha256": sha256(onnx_path), "resolution": res, "source": str(path)}
    return entry, (res, res), parity(encoder, onnx_path, images)


def run(cfg: ExportConfig) -> str:
    """`dydex export`: export, say what was written."""
    manifest = export(cfg)
    files = [p["file"] for p in manifest["policies"].values()]
    if manifest["encoder"]:
        files.append(manifest["encoder"]["file"])
    worst = max(manifest["parity"].values())
    return (
        f"exported {manifest['checkpoint']} ({manifest['features']['source']} features) to {cfg.out}: "
        f"{', '.join(files)}, robot.mjb, manifest.json; largest |onnxruntime - torch| {worst:.2g}"
    )


@dataclass
class DeployCheckConfig:
    """Check an export folder: every file's hash, the models load in onnxruntime, one runtime step."""

    export: Path = Path("out/export/mappo_rgb")
    """An export folder (`dydex export --out`)."""


def check(cfg: DeployCheckConfig) -> str:
    """`dydex deploy check`: verify the export and run one step on a blank frame at the hold pose."""
    from dydex.deploy.runtime import Runtime

    runtime = Runtime(cfg.export)
    m = runtime.manifest
    frame = (
        np.zeros(runtime.image_shape, dtype=np.uint8) if m.feature_mode == "rgb" else np.zeros(m.feature_dim)
    )
    q = {a: np.zeros(runtime.n_joints[a]) for a in runtime.agents}
    cmd = runtime.step(frame, q, q, np.zeros(3), 0.0)
    finite = all(np.all(np.isfinite(v)) for v in [*cmd.arm_velocity.values(), *cmd.hand_position.values()])
    if not finite:
        raise ValueError(f"{cfg.export}: the runtime's first command is not finite")
    agents = ", ".join(f"{a} ({runtime.n_joints[a]} joints)" for a in runtime.agents)
    return (
        f"{cfg.export}: manifest format {m.data['format']}, {m.feature_mode} features, "
        f"{m.data['control']['rate_hz']:.0f} Hz, agents {agents}, policies {', '.join(m.data['policies'])}; "
        "hashes match, the models run"
    )
