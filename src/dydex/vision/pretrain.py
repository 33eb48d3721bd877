"""`dydex vision pretrain` and `dydex vision eval`: fit the encoder to mask labels, report per object.

Pretraining (paper §III-B.1): the encoder's linear head regresses f_i = (delta, x_c, y_c) from the
image with L = || f_o - f_i ||_2^2 (Eq. 11; averaged over the batch and the 3 labels), Adam,
lr 1e-4. With `EncoderConfig.target` "geometric" the same loss fits f itself to the geometric
feature source's 8-vector of each frame's state (rollout frames only). Splits by object: the
training objects are fitted (on rollouts of one seed) and checked on held-out rollouts of another
seed (`val`); the unseen objects are never fitted (`unseen`, the generalisation figure).

Example:
    dydex vision pretrain --resolution 96 --time-budget-s 150 --out checkpoints --run-name vision
    dydex vision eval --checkpoint checkpoints/vision/encoder.pt --objects all
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dydex.vision.data import (
    DemoKeys,
    Frames,
    PolicyFramesConfig,
    RolloutDataConfig,
    generate_frames,
    generate_policy_frames,
    read_demo_frames,
)
from dydex.vision.encoder import (
    EncoderConfig,
    VisionEncoder,
    jsonable,
    load_encoder,
    num_parameters,
    save_encoder,
)
from dydex.vision.labels import TARGETS

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[3] / "checkpoints" / "vision" / "encoder.pt"
"""The committed pretrained encoder (repository checkout)."""


@dataclass
class PretrainConfig:
    """Pretrain the vision encoder on (image, mask-label) pairs."""

    out: Path = Path("runs")
    """Parent directory of the run directory."""
    run_name: str = ""
    """Run directory name; empty: vision__{resolution}px__s{seed}__{time}."""
    resolution: int = 96
    """Square head-camera image side, pixels."""
    train_objects: str = "train"
    """Objects fitted (and validated on held-out rollouts)."""
    unseen_objects: str = "unseen"
    """Objects only evaluated (generalisation); empty to skip."""
    data: RolloutDataConfig = field(default_factory=RolloutDataConfig)
    """Rollouts that generate the training frames."""
    policy_frames: PolicyFramesConfig = field(default_factory=PolicyFramesConfig)
    """Frames of a trained pair's own handovers on the training objects, fitted beside the rollout
    frames and checked on a held-out seed (`val_policy`); off without a checkpoint."""
    val_steps: int = 40
    """Rendered frames per env of the held-out rollouts (val, val_policy and unseen)."""
    dataset: Path | None = None
    """A demos HDF5 to read frames from instead of generating them: split by object as above, and
    the training objects' episodes into fit / val (every 5th episode of an object)."""
    dataset_keys: DemoKeys = field(default_factory=DemoKeys)
    """Layout of that file."""
    cache_dir: Path | None = None
    """Keep generated frames here (one .npz per split, keyed by everything that makes them) and reuse them."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    """Architecture and target. With `init_checkpoint` the architecture is the checkpoint's and only
    `target` is read: a "mask" encoder started toward "geometric" keeps every weight but its head."""
    init_checkpoint: Path | None = None
    """Start from this encoder's weights (continue or fine-tune; the optimiser starts afresh)."""
    lr: float = 1e-4
    """Adam learning rate (the paper's 1e-4)."""
    hflip: bool = True
    """Augment: mirror half of each batch left-right, with x_c -> 1 - x_c where the object is seen."""
    batch_size: int = 32
    """Images per optimisation step."""
    max_steps: int = 3000
    """Optimisation steps (upper bound)."""
    time_budget_s: float = 0.0
    """Stop optimising after this many seconds (data generation not counted); 0: no limit."""
    eval_every: int = 400
    """Optimisation steps between evaluations on the held-out frames."""
    log_every: int = 25
    """Optimisation steps between training-loss log rows."""
    seed: int = 0
    """Seeds the rollouts (train: seed, val: seed + 1, unseen: seed + 2) and the optimiser's sampling."""
    torch_threads: int = 1
    """torch intra-op threads."""
    progress: bool = True
    """Show progress bars."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"PretrainConfig.seed must be >= 0, got {self.seed}")
        if not 16 <= self.resolution <= 256:
            raise ValueError(f"PretrainConfig.resolution must be in [16, 256] pixels, got {self.resolution}")
        for name in ("val_steps", "batch_size", "max_steps", "eval_every", "log_every", "torch_threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"PretrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"PretrainConfig.lr must be > 0, got {self.lr}")
        if self.time_budget_s < 0:
            raise ValueError(f"PretrainConfig.time_budget_s must be >= 0 s, got {self.time_budget_s}")


def _cached(cfg: PretrainConfig, key: list, make) -> Frames:
    """`make()`, kept in `cfg.cache_dir` (if set) under a digest of `key` and read back from there."""
    if cfg.cache_dir is None:
        return make()
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    cache = Path(cfg.cache_dir) / f"frames_{cfg.resolution}px_{digest}.npz"
    if cache.exists():
        with np.load(cache) as z:
            features = z["features"] if "features" in z else None
            names = [str(n) for n in z["object_names"]]
            return Frames(z["images"], z["labels"], z["object_index"], names, features)
    frames = make()
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        cache,
        images=frames.images,
        labels=frames.labels,
        object_index=frames.object_index,
        object_names=np.array(frames.object_names),
        features=frames.features,
    )
    return frames


def _frames(cfg: PretrainConfig, objects: str, steps: int, seed: int, part: str = "all") -> Frames:
    """Frames of `objects`: from the dataset's `part` of episodes, or from rollouts seeded `seed`."""
    if cfg.dataset is not None:
        from dydex.assets.objects import resolve_objects

        names = [o.name for o in resolve_objects(objects)]
        return read_demo_frames(cfg.dataset, cfg.dataset_keys, names, part=part)
    data = dataclasses.replace(cfg.data, steps=steps)
    key = [objects, cfg.resolution, seed, jsonable(data)]
    make = functools.partial(generate_frames, objects, data, cfg.resolution, seed, cfg.progress)
    return _cached(cfg, key, make)


def _policy_frames(cfg: PretrainConfig, steps: int, seed: int) -> Frames:
    """Frames of the `policy_frames` pair's handovers of the training objects, seeded `seed`."""
    from dydex.eval.evaluate import checkpoint_file

    data = dataclasses.replace(cfg.policy_frames, steps=steps)
    weights = hashlib.sha1(checkpoint_file(Path(data.checkpoint)).read_bytes()).hexdigest()
    key = ["policy", cfg.train_objects, cfg.resolution, seed, jsonable(data), weights]
    objects = cfg.train_objects
    make = functools.partial(generate_policy_frames, objects, data, cfg.resolution, seed, cfg.progress)
    return _cached(cfg, key, make)


def mirror_half(
    images: torch.Tensor, labels: torch.Tensor, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror a random half of a batch left-right; a seen object's x_c becomes 1 - x_c (and, for a
    geometric f, its box's x_min, x_max become 1 - x_max, 1 - x_min).

    images: Shape: (B, H, W, 3) uint8. labels: (delta, x_c, y_c) or a geometric f, Shape: (B, 3 or 8).
    """
    flip = torch.rand(len(images), generator=gen) < 0.5
    images, labels = images.clone(), labels.clone()
    images[flip] = images[flip].flip(dims=(2,))
    seen = flip & (labels[:, 0] > 0)
    labels[seen, 1] = 1.0 - labels[seen, 1]
    if labels.shape[1] == len(TARGETS["geometric"]):
        x_min, x_max = labels[seen, 3].clone(), labels[seen, 5].clone()
        labels[seen, 3], labels[seen, 5] = 1.0 - x_max, 1.0 - x_min
    return images, labels


@torch.no_grad()
def per_object_mse(
    model: VisionEncoder, frames: Frames, batch_size: int = 256
) -> dict[str, dict[str, float]]:
    """Target MSE per object (mean over its frames of the squared error, per target part and averaged;
    the parts are the model's target's, `labels.TARGETS`).

    Returns: name -> {"mse", "delta", "x_c", "y_c", ..., "frames", "visible"}, plus "all" over every frame.
    """
    was_training = model.training
    model.eval()
    pred = np.concatenate(
        [
            model.predict_targets(frames.images[i : i + batch_size]).numpy()
            for i in range(0, len(frames), batch_size)
        ]
    )
    model.train(was_training)
    targets = frames.targets(model.cfg.target)
    err = (pred - targets) ** 2  # (M, 3 or 8)
    parts = TARGETS[model.cfg.target]
    out: dict[str, dict[str, float]] = {}
    groups = [(n, frames.object_index == k) for k, n in enumerate(frames.object_names)]
    for name, rows in [*groups, ("all", np.ones(len(frames), dtype=bool))]:
        if not rows.any():
            continue
        e = err[rows]
        row = {"mse": float(e.mean()), **{lbl: float(e[:, j].mean()) for j, lbl in enumerate(parts)}}
        row["frames"] = int(rows.sum())
        row["visible"] = float((frames.labels[rows, 0] > 0).mean())
        out[name] = row
    return out


def format_table(results: dict[str, dict[str, dict[str, float]]]) -> str:
    """Markdown table: split, object, frames, visible share, MSE and its per-target parts."""
    first = next(iter(next(iter(results.values())).values()))
    parts = [k for k in first if k not in ("mse", "frames", "visible")]
    lines = [
        "| split | object | frames | visible | MSE | " + " | ".join(parts) + " |",
        "|---" * (5 + len(parts)) + "|",
    ]
    for split, table in results.items():
        for name, r in table.items():
            cells = " | ".join(f"{r[p]:.2e}" for p in parts)
            head = f"| {split} | {name} | {r['frames']} | {r['visible']:.2f} | {r['mse']:.2e} |"
            lines.append(f"{head} {cells} |")
    return "\n".join(lines)


def pretrain(cfg: PretrainConfig) -> Path:
    """Generate (or read) frames, fit the encoder, evaluate per object, write the checkpoint.

    Writes under `cfg.out / run_name`: encoder.pt (+ encoder.pt.json: architecture, resolution,
    resolved config, results), config.json, metrics.csv, TensorBoard events, eval.md.
    Returns the checkpoint path.
    """
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    name = cfg.run_name or f"vision__{cfg.resolution}px__s{cfg.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(cfg.out) / name
    run_dir.mkdir(parents=True, exist_ok=True)
    resolved = _resolved(cfg)
    (run_dir / "config.json").write_text(json.dumps(resolved, indent=2) + "\n")

    t0 = time.perf_counter()
    train = _frames(cfg, cfg.train_objects, cfg.data.steps, cfg.seed, part="fit")
    held_out = {"val": _frames(cfg, cfg.train_objects, cfg.val_steps, cfg.seed + 1, part="held_out")}
    if cfg.policy_frames.checkpoint is not None:
        train = Frames.concat([train, _policy_frames(cfg, cfg.policy_frames.steps, cfg.seed)])
        held_out["val_policy"] = _policy_frames(cfg, cfg.val_steps, cfg.seed + 1)
    if cfg.unseen_objects:
        held_out["unseen"] = _frames(cfg, cfg.unseen_objects, cfg.val_steps, cfg.seed + 2)
    data_s = time.perf_counter() - t0

    if cfg.init_checkpoint is not None:
        model, init_meta = load_encoder(cfg.init_checkpoint)
        if int(init_meta["resolution"]) != cfg.resolution:
            raise ValueError(
                f"PretrainConfig.init_checkpoint was trained at {init_meta['resolution']} px, "
                f"resolution is {cfg.resolution}"
            )
        model = retarget(model, cfg.encoder.target)
        model.train()
        prior_steps = int(init_meta.get("total_steps", init_meta.get("steps", 0)))
    else:
        model, prior_steps = VisionEncoder(cfg.encoder), 0
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    images = torch.from_numpy(train.images)
    labels = torch.from_numpy(train.targets(model.cfg.target))
    gen = torch.Generator().manual_seed(cfg.seed)
    writer = SummaryWriter(str(run_dir))
    csv_file = (run_dir / "metrics.csv").open("w", newline="")
    log = csv.writer(csv_file)
    log.writerow(["step", "time_s", "images", "train_mse", *(f"{s}_mse" for s in held_out)])
    bar = tqdm(total=cfg.max_steps, desc="pretrain", unit="step", disable=not cfg.progress)
    start, running, step = time.perf_counter(), [], 0
    try:
        while step < cfg.max_steps:
            if cfg.time_budget_s and time.perf_counter() - start > cfg.time_budget_s:
                break
            rows = torch.randint(len(train), (cfg.batch_size,), generator=gen)
            x, y = images[rows], labels[rows]
            if cfg.hflip:
                x, y = mirror_half(x, y, gen)
            loss = torch.mean((model.predict_targets(x) - y) ** 2)  # Eq. 11
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            running.append(loss.item())
            bar.update(1)
            evaluate_now = step % cfg.eval_every == 0
            if step % cfg.log_every == 0 or evaluate_now:
                train_mse = float(np.mean(running))
                running.clear()
                writer.add_scalar("losses/train_mse", train_mse, step)
                held = {}
                if evaluate_now:
                    held = {s: per_object_mse(model, f)["all"]["mse"] for s, f in held_out.items()}
                    for s, v in held.items():
                        writer.add_scalar(f"eval/{s}_mse", v, step)
                    bar.set_postfix(train=f"{train_mse:.2e}", **{s: f"{v:.2e}" for s, v in held.items()})
                elapsed = time.perf_counter() - start
                held_row = [held.get(s, "") for s in held_out]
                log.writerow([step, f"{elapsed:.2f}", step * cfg.batch_size, train_mse, *held_row])
                csv_file.flush()
    finally:
        bar.close()
        train_s = time.perf_counter() - start
        csv_file.close()

    results = {
        "train": per_object_mse(model, train),
        **{s: per_object_mse(model, f) for s, f in held_out.items()},
    }
    for s, table in results.items():
        writer.add_scalar(f"final/{s}_mse", table["all"]["mse"], step)
    writer.close()
    (run_dir / "eval.md").write_text(format_table(results) + "\n")
    meta = {
        "resolution": cfg.resolution,
        "config": resolved,
        "steps": step,
        "total_steps": prior_steps + step,
        "images_seen": step * cfg.batch_size,
        "train_frames": len(train),
        "data_seconds": round(data_s, 1),
        "train_seconds": round(train_s, 1),
        "parameters": num_parameters(model),
        "results": results,
        "image_source": "dataset" if cfg.dataset is not None else "env rollouts (dydex.vision.data)",
    }
    return save_encoder(run_dir / "encoder.pt", model, meta)


def retarget(model: VisionEncoder, target: str) -> VisionEncoder:
    """`model` with pretraining target `target`: itself if it has it, else the same architecture
    with every weight but the head (which the "geometric" target has not, and "mask" starts afresh)."""
    if model.cfg.target == target:
        return model
    other = VisionEncoder(dataclasses.replace(model.cfg, target=target))
    weights = {k: v for k, v in model.state_dict().items() if not k.startswith("head.")}
    missing, unexpected = other.load_state_dict(weights, strict=False)
    if unexpected or any(not k.startswith("head.") for k in missing):
        raise ValueError(f"retarget: weights do not match ({missing}, {unexpected})")
    return other


def _resolved(cfg: PretrainConfig) -> dict:
    return jsonable(cfg)


@dataclass
class VisionEvalConfig:
    """Label MSE of a pretrained encoder per object, on fresh rollouts at its training resolution."""

    checkpoint: Path = DEFAULT_CHECKPOINT
    """Encoder checkpoint (from `dydex vision pretrain`)."""
    objects: str = "all"
    """Objects to evaluate; "all" gives the train and unseen splits."""
    steps: int = 60
    """Rendered frames per env."""
    envs_per_object: int = 4
    """Parallel envs per object (frames per object: steps x envs_per_object)."""
    seed: int = 100
    """Seed of the evaluation rollouts (distinct from pretraining's)."""
    out: Path | None = None
    """Also write the table (markdown) here."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"VisionEvalConfig.seed must be >= 0, got {self.seed}")
        if self.steps < 1 or self.envs_per_object < 1:
            raise ValueError(
                "VisionEvalConfig.steps and envs_per_object must be >= 1, "
                f"got {self.steps}, {self.envs_per_object}"
            )


def evaluate(cfg: VisionEvalConfig) -> str:
    """Per-object label MSE as a markdown table (returned; also written to `cfg.out` if set)."""
    from dydex.assets.objects import TRAIN_OBJECTS, resolve_objects

    model, meta = load_encoder(cfg.checkpoint)
    data = RolloutDataConfig(envs_per_object=cfg.envs_per_object, steps=cfg.steps)
    names = [o.name for o in resolve_objects(cfg.objects)]
    splits = {
        "train objects": [n for n in names if n in TRAIN_OBJECTS],
        "unseen objects": [n for n in names if n not in TRAIN_OBJECTS],
    }
    results = {}
    for split, objs in splits.items():
        if objs:
            frames = generate_frames(",".join(objs), data, int(meta["resolution"]), cfg.seed, progress=True)
            results[split] = per_object_mse(model, frames)
    table = format_table(results)
    if cfg.out is not None:
        Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.out).write_text(table + "\n")
    return table
