"""The human policy pi* (paper §III-B, "Pretrained Human Policy"): behaviour cloning of demonstrations.

pi*(a | o*) = N(mu(o*), diag(sigma^2)), o* = (q_throw 13, p_target 3, p_obj 3) = 19, a the thrower's
13-dimensional normalised action (Eq. 1). mu is a 3-layer MLP (three linear layers, ELU between)
on standardised inputs, trained with MSE and Adam at lr 1e-4 (the paper: 10k epochs).

How sigma is obtained: after the MSE fit, sigma_j is the root-mean-square residual of action
dimension j on the held-out episodes, floored at `min_std`. For a Gaussian with a fixed mean this
is the maximum-likelihood sigma, so pi* is the Gaussian that best explains unseen demonstrations
given the mean the paper trains; measuring it on held-out episodes makes it the prediction error
of mu rather than its (smaller) training error; the floor keeps the KL of Eq. 12, which divides
by sigma_throw and takes log sigma_*, finite on dimensions the demonstrations never vary
(e.g. the grip before release). sigma is state-independent.

Example:
    dydex bc train --data out/demos.h5 --out out/bc --epochs 10000
    dydex bc eval --checkpoint out/bc/policy.pt --episodes-per-object 10
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dydex.envs.layout import DEFAULT_LAYOUT
from dydex.runs import RunLogger, atomic_save
from dydex.serialize import to_jsonable, write_json

OBS_DIM = DEFAULT_LAYOUT.human.dim  # o* = (q_throw 13, p_target 3, p_obj 3), `envs.layout`
ACTION_DIM = DEFAULT_LAYOUT.action["thrower"].dim
CHECKPOINT = "policy.pt"
CONFIG = "config.json"


@dataclass(frozen=True)
class HumanPolicyConfig:
    """The network of pi*."""

    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths: two hidden layers make the paper's 3-layer MLP (three linear layers)."""
    activation: str = "elu"
    """Non-linearity between layers: "elu", "relu" or "tanh"."""
    min_std: float = 0.02
    """Floor on sigma (normalised action units)."""

    def __post_init__(self) -> None:
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"HumanPolicyConfig.hidden must be positive widths, got {self.hidden}")
        if self.activation not in ("elu", "relu", "tanh"):
            raise ValueError(
                f"HumanPolicyConfig.activation must be elu, relu or tanh, got {self.activation!r}"
            )
        if not self.min_std > 0:
            raise ValueError(f"HumanPolicyConfig.min_std must be > 0, got {self.min_std}")


class HumanPolicy(nn.Module):
    """pi*(a | o*): an MLP mean on standardised o* and a state-independent sigma.

    Shapes: o* (batch, 19) -> mean (batch, 13); std (13,).
    """

    def __init__(self, cfg: HumanPolicyConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or HumanPolicyConfig()
        act = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh}[self.cfg.activation]
        dims = (OBS_DIM, *self.cfg.hidden)
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            layers += [nn.Linear(a, b), act()]
        layers.append(nn.Linear(dims[-1], ACTION_DIM))
        self.net = nn.Sequential(*layers)
        self.register_buffer("obs_mean", torch.zeros(OBS_DIM))
        self.register_buffer("obs_std", torch.ones(OBS_DIM))
        self.register_buffer("std", torch.ones(ACTION_DIM))

    def forward(self, o_star: torch.Tensor) -> torch.Tensor:
        """The mean action mu(o*). Shape: (..., 19) -> (..., 13)."""
        return self.net((o_star - self.obs_mean) / self.obs_std)

    def distribution(self, o_star: torch.Tensor) -> torch.distributions.Normal:
        """pi*(. | o*) as a diagonal Gaussian (what the KL regulariser of Eq. 12 compares against)."""
        mean = self(o_star)
        return torch.distributions.Normal(mean, self.std.expand_as(mean))

    @torch.no_grad()
    def act(self, o_star: np.ndarray) -> np.ndarray:
        """Deterministic action (the mean, clipped to the action bounds). Shape: (n, 19) -> (n, 13)."""
        x = torch.as_tensor(o_star, dtype=torch.float32)
        return self(x).clamp(-1.0, 1.0).numpy().astype(np.float64)


@dataclass
class BCTrainConfig:
    """Train pi* on a demonstration file by behaviour cloning (MSE)."""

    data: Path = Path("out/demos.h5")
    """Demonstration file (`dydex demos record`)."""
    out: Path = Path("out/bc")
    """Output folder: policy.pt, config.json, losses.csv."""
    epochs: int = 10000
    """Passes over the training steps (the paper: 10k)."""
    batch_size: int = 4096
    """Steps per Adam update."""
    lr: float = 1e-4
    """Adam learning rate (the paper: 1e-4)."""
    val_fraction: float = 0.1
    """Share of episodes held out for validation and for sigma (at least one when there are two)."""
    seed: int = 0
    """Seed of the split, the initialisation and the minibatch order."""
    log_every: int = 10
    """Epochs between validation evaluations (written to losses.csv)."""
    drop_rest: bool = True
    """Drop each episode's leading frames in which the arm is commanded to stay still (every arm
    action below `rest_threshold`). o* holds no time, so the demonstrations' random reaction delay
    makes the grasp pose mean both "wait" and "start"; their average is ~0, and a deterministic
    mean then waits forever."""
    rest_threshold: float = 0.01
    """Normalised arm action below which a leading frame counts as rest."""
    num_threads: int = 0
    """torch CPU threads (0: torch's default; 1 is fastest on a machine shared with other work)."""
    policy: HumanPolicyConfig = field(default_factory=HumanPolicyConfig)
    """The network."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"BCTrainConfig.seed must be >= 0, got {self.seed}")
        for name in ("epochs", "batch_size", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"BCTrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"BCTrainConfig.lr must be > 0, got {self.lr}")
        if self.num_threads < 0:
            raise ValueError(f"BCTrainConfig.num_threads must be >= 0, got {self.num_threads}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"BCTrainConfig.val_fraction must be in [0, 1), got {self.val_fraction}")


def split_episodes(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Episode indices for training and validation (validation empty with fewer than 2 episodes)."""
    order = np.random.default_rng(seed).permutation(n)
    n_val = 0 if n < 2 or val_fraction == 0 else max(1, int(round(val_fraction * n)))
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


def moving_frames(dataset, threshold: float) -> np.ndarray:
    """Steps from the first one whose arm action reaches `threshold` on, per episode. Shape: (N,) bool."""
    moving = np.abs(dataset.arrays["action"][:, :7]).max(axis=1) >= threshold
    keep = np.zeros(len(moving), dtype=bool)
    for e in range(len(dataset.lengths)):
        idx = np.flatnonzero(dataset.episode_index == e)
        started = np.flatnonzero(moving[idx])
        if started.size:
            keep[idx[started[0] :]] = True
    return keep


def _mse(policy: HumanPolicy, x: torch.Tensor, y: torch.Tensor) -> float:
    with torch.no_grad():
        return float(((policy(x) - y) ** 2).mean()) if len(x) else float("nan")


def train_bc(cfg: BCTrainConfig) -> Path:
    """Fit pi* and write it to `cfg.out`. Returns the checkpoint's path."""
    from tqdm import tqdm

    from dydex.demos.dataset import DemoDataset

    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    full = DemoDataset(cfg.data)
    train_ids, val_ids = split_episodes(len(full.names), cfg.val_fraction, cfg.seed)
    keep = moving_frames(full, cfg.rest_threshold) if cfg.drop_rest else np.ones(len(full), dtype=bool)
    sel_train = np.isin(full.episode_index, train_ids)
    x_all = torch.as_tensor(full.arrays["o_star"], dtype=torch.float32)
    y_all = torch.as_tensor(full.arrays["action"], dtype=torch.float32)
    x, y = x_all[sel_train & keep], y_all[sel_train & keep]
    x_val, y_val = x_all[~sel_train & keep], y_all[~sel_train & keep]
    if len(x) == 0:
        raise ValueError(f"{cfg.data} holds no training steps")

    policy = HumanPolicy(cfg.policy)
    policy.obs_mean.copy_(x.mean(0))
    policy.obs_std.copy_(x.std(0, unbiased=False).clamp_min(1e-3))
    optim = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    history = []
    cfg.out.mkdir(parents=True, exist_ok=True)
    log = RunLogger(cfg.out, step_key="epoch", tensorboard=False, filename="losses.csv")
    start = time.time()
    bar = tqdm(range(cfg.epochs), desc="bc epochs")
    for epoch in bar:
        total = 0.0
        for batch in torch.randperm(len(x), generator=gen).split(cfg.batch_size):
            loss = ((policy(x[batch]) - y[batch]) ** 2).mean()  # MSE (§III-B)
            optim.zero_grad()
            loss.backward()
            optim.step()
            total += loss.item() * len(batch)
        if (epoch + 1) % cfg.log_every == 0 or epoch == 0 or epoch + 1 == cfg.epochs:
            row = {"epoch": epoch + 1, "train_mse": total / len(x), "val_mse": _mse(policy, x_val, y_val)}
            history.append(row)
            log.log(epoch + 1, {k: v for k, v in row.items() if k != "epoch"})
            bar.set_postfix(train=f"{row['train_mse']:.4f}", val=f"{row['val_mse']:.4f}")

    # sigma: RMS residual on held-out episodes (training ones if there are none), floored.
    xs, ys = (x_val, y_val) if len(x_val) else (x, y)
    with torch.no_grad():
        residual = torch.sqrt(((policy(xs) - ys) ** 2).mean(0))
    policy.std.copy_(residual.clamp_min(cfg.policy.min_std))

    log.close()
    path = atomic_save(policy.state_dict(), cfg.out / CHECKPOINT)
    resolved = {
        "train": to_jsonable(cfg),
        "policy": to_jsonable(cfg.policy),
        "obs_dim": OBS_DIM,
        "action_dim": ACTION_DIM,
        "episodes": {"train": len(train_ids), "val": len(val_ids)},
        "steps": {"train": int(len(x)), "val": int(len(x_val)), "dropped_rest": int((~keep).sum())},
        "final": history[-1],
        "std": policy.std.tolist(),
        "std_from": "validation residuals" if len(x_val) else "training residuals",
        "seconds": time.time() - start,
    }
    write_json(cfg.out / CONFIG, resolved)
    return path


def load_human_policy(path: str | Path) -> HumanPolicy:
    """Load pi* from its checkpoint (or the folder holding it); config.json must lie next to it."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    config_path = path.parent / CONFIG
    if not path.is_file() or not config_path.is_file():
        raise FileNotFoundError(f"expected {path} and {config_path} (written by `dydex bc train`)")
    resolved = json.loads(config_path.read_text())
    p = resolved["policy"]
    policy = HumanPolicy(
        HumanPolicyConfig(hidden=tuple(p["hidden"]), activation=p["activation"], min_std=p["min_std"])
    )
    from dydex.checkpoints import load

    policy.load_state_dict(load(path, "human policy", weights_only=True, map_location="cpu"))
    policy.eval()
    return policy


def human_thrower_fn(policy: HumanPolicy):
    """pi*'s mean as a thrower for `demos.evaluate.run_episodes`: o* from the env's observation."""
    from dydex.demos.dataset import o_star

    def act(env, obs: dict) -> np.ndarray:
        part = env.layout.obs["thrower"]
        q, p_target = part.read(obs["thrower"], "q"), part.read(obs["thrower"], "p_target")
        return policy.act(o_star(q, p_target, env.object_pos))

    return act


@dataclass
class BCEvalConfig:
    """Evaluate pi*: its losses, and its closed-loop throws beside the scripted thrower's."""

    checkpoint: Path = Path("out/bc/policy.pt")
    """pi*'s checkpoint (config.json next to it)."""
    data: Path | None = None
    """A demonstration file to report pi*'s MSE on (None: the losses stored at training)."""
    objects: str = "train"
    """Objects thrown in the closed-loop measure."""
    episodes_per_object: int = 10
    """Closed-loop throws per object, for pi* and for the scripted thrower each."""
    num_envs: int = 9
    """Parallel envs."""
    seed: int = 0
    """Seed of the env (targets) and the scripted thrower, the same for both throwers."""
    compare_scripted: bool = True
    """Also measure the scripted thrower on the same seed."""
    figure: Path | None = None
    """Write the hand and object trajectories of some throws of each thrower here (PNG)."""
    randomize: bool = False
    """Domain randomisation on (observation and action noise included) for both throwers."""
    action_filter: float | None = None
    """The thrower's weight in `EnvConfig.action_filter`, for both throwers (1: no filter); None:
    the one pi* acts under (`acting_action_filter`: its config.json's
    `dagger.checkpoint_action_filter`, else `dagger.action_filter`, else 1)."""
    out: Path | None = None
    """Write `bc_eval.json` here: within_5cm, within_10cm (pi*'s closest approach to p_target),
    scripted_within_5cm, scripted_within_10cm, per object and pooled; human_likeness (mean arm
    jerk RMS, apex, curvature), the scripted thrower's and their ratio."""
    num_threads: int = 0
    """Simulation threads (0: one per CPU)."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"BCEvalConfig.seed must be >= 0, got {self.seed}")
        if self.episodes_per_object < 1 or self.num_envs < 1:
            raise ValueError(
                "BCEvalConfig.episodes_per_object and num_envs must be >= 1, "
                f"got {self.episodes_per_object}, {self.num_envs}"
            )
        if self.action_filter is not None and not 0.0 < self.action_filter <= 1.0:
            raise ValueError(f"BCEvalConfig.action_filter must be in (0, 1], got {self.action_filter}")


def trained_action_filter(checkpoint: str | Path) -> float:
    """The thrower's arm filter weight pi* was trained under (1 if its config.json has none)."""
    return float(_dagger_config(checkpoint).get("action_filter", 1.0))


def acting_action_filter(checkpoint: str | Path) -> float:
    """The thrower's arm filter weight pi* acts under: its config.json's
    `dagger.checkpoint_action_filter` where set, else the one it was trained under."""
    acting = _dagger_config(checkpoint).get("checkpoint_action_filter")
    return trained_action_filter(checkpoint) if acting is None else float(acting)


def _dagger_config(checkpoint: str | Path) -> dict:
    path = Path(checkpoint)
    config = (path if path.is_dir() else path.parent) / CONFIG
    return (json.loads(config.read_text()) if config.is_file() else {}).get("dagger", {})


def eval_bc(cfg: BCEvalConfig) -> str:
    """Run the evaluation; returns a report (losses and markdown tables)."""
    from dydex.demos.evaluate import (
        format_table,
        human_likeness_hooks,
        make_env,
        mean_human_likeness,
        run_episodes,
        scripted_thrower_fn,
        summarize,
    )
    from dydex.demos.scripted import ScriptedThrowerConfig

    policy = load_human_policy(cfg.checkpoint)
    resolved = (
        json.loads((Path(cfg.checkpoint).parent / CONFIG).read_text())
        if Path(cfg.checkpoint).is_file()
        else {}
    )
    lines = []
    if cfg.data is not None:
        from dydex.demos.dataset import DemoDataset

        ds = DemoDataset(cfg.data)
        x = torch.as_tensor(ds.arrays["o_star"], dtype=torch.float32)
        y = torch.as_tensor(ds.arrays["action"], dtype=torch.float32)
        lines.append(f"MSE on {cfg.data}: {_mse(policy, x, y):.5f} ({len(x)} steps)")
    elif "final" in resolved:
        f = resolved["final"]
        after = f"{f['epoch']} epochs" if "epoch" in f else f"{f.get('round', '?')} DAgger rounds"
        lines.append(f"training: train MSE {f['train_mse']:.5f}, val MSE {f['val_mse']:.5f} after {after}")
    lines.append("sigma: " + " ".join(f"{s:.3f}" for s in policy.std.tolist()))
    action_filter = acting_action_filter(cfg.checkpoint) if cfg.action_filter is None else cfg.action_filter
    lines.append(f"thrower arm filter weight: {action_filter:g}")
    results = {}
    runs = [("pi*", human_thrower_fn(policy))]
    for name, make in runs + ([("scripted", None)] if cfg.compare_scripted else []):
        env = make_env(
            cfg.objects, cfg.num_envs, cfg.randomize, cfg.num_threads, cfg.seed, action_filter=action_filter
        )
        thrower = make if make is not None else scripted_thrower_fn(env, ScriptedThrowerConfig(), cfg.seed)
        frame, figures = human_likeness_hooks(env)
        results[name] = run_episodes(
            env, thrower, cfg.episodes_per_object, cfg.seed, frame_fn=frame, on_episode=figures, progress=True
        )
        human = mean_human_likeness(results[name])
        lines += ["", format_table(summarize(results[name]), name)]
        lines.append(
            f"human-likeness ({name}, means): arm jerk RMS {human['jerk_rms']:.0f} rad/s^3, apex above "
            f"release {human['apex']:.3f} m, curvature {human['curvature']:.2f} 1/m"
        )
    if cfg.figure is not None:
        from dydex.demos.figure import plot_trajectories

        order = [k for k in ("scripted", "pi*") if k in results]
        plot_trajectories({k: results[k] for k in order}, cfg.figure)
        lines.append(f"\nfigure: {cfg.figure}")
    if cfg.out is not None:
        human = {k: mean_human_likeness(v) for k, v in results.items()}
        path = write_bc_eval(cfg, {k: summarize(v) for k, v in results.items()}, action_filter, human)
        lines.append(f"\nwritten: {path}")
    return "\n".join(lines)


def write_bc_eval(
    cfg: BCEvalConfig, summaries: dict, action_filter: float = 1.0, human: dict | None = None
) -> Path:
    """`cfg.out/bc_eval.json` from per-thrower `demos.evaluate.summarize` results and, where given,
    their human-likeness means (`mean_human_likeness`, per thrower)."""

    def shares(s) -> dict:
        return {
            "within_5cm": s.closest_within[0.05],
            "within_10cm": s.closest_within[0.10],
            "aimed_within_5cm": s.aimed_within[0.05],
            "median_closest_m": s.median_closest,
            "throws": s.n,
        }

    mine = summaries["pi*"]
    result = {
        "checkpoint": str(cfg.checkpoint),
        "objects": cfg.objects,
        "randomize": cfg.randomize,
        "action_filter": action_filter,
        "seed": cfg.seed,
        "episodes_per_object": cfg.episodes_per_object,
        **{k: v for k, v in shares(mine["all"]).items() if k != "throws"},
        "per_object": {name: shares(s) for name, s in mine.items() if name != "all"},
    }
    if "scripted" in summaries:
        base = summaries["scripted"]
        result["scripted_within_5cm"] = base["all"].closest_within[0.05]
        result["scripted_within_10cm"] = base["all"].closest_within[0.10]
        result["scripted_per_object"] = {name: shares(s) for name, s in base.items() if name != "all"}
    if human is not None:
        result["human_likeness"] = human["pi*"]
        if "scripted" in human:
            result["scripted_human_likeness"] = human["scripted"]
            result["human_likeness_ratio"] = {k: human["pi*"][k] / human["scripted"][k] for k in human["pi*"]}
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    write_json(Path(cfg.out) / "bc_eval.json", result)
    return Path(cfg.out) / "bc_eval.json"
