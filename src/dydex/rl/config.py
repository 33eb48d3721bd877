"""Training configuration: MAPPO hyperparameters and the two profiles, `paper` and `cpu`."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import torch
import tyro

from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.rl.algorithm import algorithm_names
from dydex.serialize import from_jsonable

__all__ = [
    "ALGOS",
    "PROFILES",
    "MAPPOConfig",
    "TrainConfig",
    "check_lr_schedule",
    "from_jsonable",
    "load_run_config",
    "resume_changes",
]

ALGOS = algorithm_names()
"""The registered learners (`rl.algorithm.ALGORITHMS`) when this module was imported."""


def check_lr_schedule(owner: str, lr: float, lr_final: float) -> None:
    """A ValueError naming `owner`'s lr and lr_final unless 0 < lr_final <= lr (the cosine decay of
    `rl.distill.round_schedule`)."""
    if not 0 < lr_final <= lr:
        raise ValueError(
            f"{owner}.lr and lr_final must satisfy 0 < lr_final <= lr, got lr {lr}, lr_final {lr_final}"
        )


@dataclass(frozen=True)
class MAPPOConfig:
    """Human-regularised MAPPO with the hybrid advantage (paper §III-C, Algorithm 1)."""

    hidden: tuple[int, ...] = (512, 512, 512)
    """Hidden layer sizes of every actor and critic (ELU)."""
    agent_hidden: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Per agent, the hidden sizes of its actor and critic where they are not `hidden` (e.g.
    `--algo.agent-hidden thrower 256 256 128`). `dydex merge` writes it: an agent that all members
    share keeps one member's width."""
    gamma: float = 0.995
    """Discount factor."""
    lam: float = 0.95
    """GAE lambda."""
    clip: float = 0.2
    """PPO clip range epsilon (policy ratio and value clipping)."""
    lr: float = 1e-4
    """Adam learning rate."""
    epochs: int = 8
    """Passes over each rollout (K)."""
    minibatch_size: int = 4096
    """Samples per gradient step (B)."""
    rollout_steps: int = 32
    """Control steps per env per iteration (T)."""
    entropy_coef: float = 0.0
    """Weight of the policies' entropy bonus."""
    value_coef: float = 1.0
    """Weight of the value loss."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip per agent."""
    init_std: float = 0.5
    """Initial standard deviation of the Gaussian policies (normalised action units)."""
    hybrid_advantage: bool = True
    """Use Eq. 14's hybrid advantage; False: plain GAE."""
    beta1: float = 0.01
    """Weight of the internal advantage min(V(s') - V(s), 0)."""
    beta2: float = 0.001
    """Weight of the N(0, 1) advantage noise."""
    lambda_reg: float = 0.2
    """Human regularisation weight (Eq. 13); 0 turns it off."""
    human_policy: Path | None = None
    """Checkpoint of the human policy pi* (`dydex bc dagger` / `dydex bc train`); required when
    lambda_reg > 0 (the profiles name the committed one, `checkpoints/human/policy.pt`)."""
    warm_start_std: float = 0.0
    """With `TrainConfig.init_from`: the actors' sigma after the warm start (0: the checkpoint's own)."""
    critic_warmup: int = 0
    """Updates at the start in which only the critics learn and the actors hold still: for a run
    warm-started from actors whose critics are untrained (`dydex experts distill`)."""
    anchor_coef: float = 0.0
    """Weight of KL(pi_0 || pi) added to each warm-started actor's loss, pi_0 the actor as
    `TrainConfig.init_from` gave it (Eq. 13's term with the starting pair in pi*'s place; 0: off).
    Keeps a fine-tuned pair near the pair it started from."""
    anchor_decay: int = 0
    """Updates over which `anchor_coef` falls linearly to 0, counted from the end of the critic
    warm-up (0: it stays constant)."""
    desired_kl: float = 0.0
    """The actor's trust region (0: off, a fixed learning rate). With it, the actor has its own
    learning rate (the critic keeps `lr`) and every actor step is measured on its minibatch,
    KL(pi_old || pi) by the (r - 1) - log r estimate: a step above twice this is undone, the rate
    divided by 1.5 and the actor stops for the rollout (the critic goes on); under half of it the
    rate is multiplied by 1.5, never above `lr` nor under `actor_lr_min` (rsl_rl's "adaptive"
    schedule, with the step checked after it is taken). Adam's step is the same size whatever the
    gradient's scale, so at a warm start's sigma of 0.01 eight steps at 1e-4 moved a distilled
    pair's actors by a KL of 10-390 nats in one iteration (docs/results.md, Ablations)."""
    actor_lr_min: float = 1e-8
    """The smallest learning rate `desired_kl` brings the actor's to."""
    freeze_warm_norm: bool = True
    """The warm-started actors keep the observation normalisers they were trained with (False:
    these go on folding in every rollout, as a fresh actor's do). A distilled actor's normaliser
    holds a few thousand samples, so one rollout of RL would otherwise move the actor's inputs."""
    algo: str = "mappo"
    """The learner (`rl.algorithm.ALGORITHMS`): "mappo", two agents (CTDE); "ppo", one agent on both
    arms through `SingleAgentHandoverEnv` (the w/o multi-agent ablation); or a registered other."""

    def __post_init__(self) -> None:
        checks = {
            "gamma": 0.0 <= self.gamma <= 1.0,
            "lam": 0.0 <= self.lam <= 1.0,
            "clip": self.clip > 0.0,
            "lr": self.lr > 0.0,
            "epochs": self.epochs >= 1,
            "minibatch_size": self.minibatch_size >= 1,
            "rollout_steps": self.rollout_steps >= 1,
            "entropy_coef": self.entropy_coef >= 0.0,
            "value_coef": self.value_coef >= 0.0,
            "max_grad_norm": self.max_grad_norm > 0.0,
            "init_std": self.init_std > 0.0,
            "beta1": self.beta1 >= 0.0,
            "beta2": self.beta2 >= 0.0,
            "lambda_reg": 0.0 <= self.lambda_reg <= 1.0,
            "critic_warmup": self.critic_warmup >= 0,
            "anchor_coef": self.anchor_coef >= 0.0,
            "anchor_decay": self.anchor_decay >= 0,
            "desired_kl": self.desired_kl >= 0.0,
            "actor_lr_min": 0.0 < self.actor_lr_min <= self.lr,
            "warm_start_std": self.warm_start_std >= 0.0,
        }
        allowed = {
            "gamma": "[0, 1]",
            "lam": "[0, 1]",
            "lambda_reg": "[0, 1]",
            "epochs": ">= 1",
            "minibatch_size": ">= 1",
            "rollout_steps": ">= 1",
            "critic_warmup": ">= 0",
            "anchor_decay": ">= 0",
            "desired_kl": ">= 0",
            "actor_lr_min": "in (0, lr]",
        }
        for name, ok in checks.items():
            if not ok:
                rule = allowed.get(name, "> 0 (>= 0 for weights)")
                raise ValueError(f"MAPPOConfig.{name} must be {rule}, got {getattr(self, name)}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(
                f"MAPPOConfig.hidden must be a non-empty tuple of positive sizes, got {self.hidden}"
            )
        for name, sizes in self.agent_hidden.items():
            if not sizes or any(h < 1 for h in sizes):
                raise ValueError(
                    f"MAPPOConfig.agent_hidden[{name!r}] must be a non-empty tuple of positive sizes, "
                    f"got {sizes}"
                )
        if self.algo not in algorithm_names():
            raise ValueError(f"MAPPOConfig.algo must be one of {algorithm_names()}, got {self.algo!r}")
        if self.human_policy is not None:
            from dydex.checkpoints import candidates

            if not any(p.exists() for p in candidates(self.human_policy)):
                raise ValueError(f"MAPPOConfig.human_policy: no such file {self.human_policy}")

    def hidden_of(self, agent: str) -> tuple[int, ...]:
        """The hidden sizes of `agent`'s actor and critic."""
        return tuple(self.agent_hidden.get(agent, self.hidden))


@dataclass(frozen=True)
class TrainConfig:
    """A training run: env, algorithm, budget, logging."""

    env: EnvConfig = field(default_factory=EnvConfig)
    """The environment."""
    algo: MAPPOConfig = field(default_factory=MAPPOConfig)
    """The algorithm."""
    profile: Annotated[str, tyro.conf.Suppress] = "custom"
    """Name of the profile this config came from (recorded in the run name; set by `dydex train
    PROFILE`, not a flag)."""
    seed: int = 0
    """Seed of the env, the networks' initialisation and the sampling (>= 0)."""
    iterations: int = 100
    """Training iterations (rollout + update)."""
    time_budget_s: float = 0.0
    """Stop after this many seconds of wall-clock (0: no limit); a checkpoint is written at the end."""
    checkpoint_every: int = 25
    """Write a checkpoint every this many iterations (and at the end)."""
    keep_checkpoint_every: int = 0
    """Also keep `checkpoint_{iteration}.pt` at every multiple of this many iterations that writes a
    checkpoint (0: only the latest, `checkpoint.pt`)."""
    log_dir: Path = Path("runs")
    """Parent directory of run directories."""
    run_name: str = ""
    """Run directory name; empty: `{task}__{profile}__{seed}__{time}`."""
    resume: Path | None = None
    """A run directory to continue from its last checkpoint, with the run's own config.json:
    `dydex train --resume RUN` needs no other flag. Of the other flags only the budget ones may
    be given with it (--iterations, --time-budget-s, --checkpoint-every, --torch-threads,
    --env.num-threads): they are applied and recorded in the run's config.json (under
    "resumed"); any other is refused, since it would change what the run computes."""
    init_from: Path | None = None
    """A checkpoint (`checkpoint.pt`) whose networks and normalisers start this run (a warm start:
    fresh env, optimiser and counters)."""
    init_agents: tuple[str, ...] = ()
    """Which agents `init_from` warm-starts (empty: all); the others start fresh."""
    device: str = "cpu"
    """torch device of the networks and the rollouts ("cpu", "cuda", "cuda:1"); under torchrun it
    also picks the backend (nccl for cuda, gloo for cpu), and a bare "cuda" is each rank's own GPU."""
    torch_threads: int = 0
    """torch intra-op threads (0: torch's default)."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"TrainConfig.seed must be >= 0, got {self.seed}")
        if self.iterations < 0:
            raise ValueError(f"TrainConfig.iterations must be >= 0, got {self.iterations}")
        if self.checkpoint_every < 1:
            raise ValueError(f"TrainConfig.checkpoint_every must be >= 1, got {self.checkpoint_every}")
        if self.keep_checkpoint_every < 0:
            raise ValueError(
                f"TrainConfig.keep_checkpoint_every must be >= 0, got {self.keep_checkpoint_every}"
            )
        if self.time_budget_s < 0:
            raise ValueError(f"TrainConfig.time_budget_s must be >= 0, got {self.time_budget_s}")
        try:
            torch.device(self.device)
        except RuntimeError:
            raise ValueError(
                f"TrainConfig.device must be a torch device (cpu, cuda, cuda:1), got {self.device!r}"
            ) from None
        # A resumed run does not warm-start again: its init_from need not exist any more.
        if self.init_from is not None and self.resume is None and not Path(self.init_from).is_file():
            raise ValueError(f"TrainConfig.init_from: no such checkpoint file {self.init_from}")
        if self.resume is not None and not (Path(self.resume) / "checkpoint.pt").exists():
            raise ValueError(f"TrainConfig.resume: no checkpoint.pt in {self.resume}")


WARM_ENV_FIELDS = (
    "feature_source",
    "action_filter",
    "thrower_history",
    "catcher_history",
    "averaged",
    "command_obs",
    "average_weight",
    "average_trend",
)
"""The env settings a warm start takes from the run that made its checkpoint: what its actors see
and the arm filter they act through."""


def warm_env(env: EnvConfig, start: str | Path) -> EnvConfig:
    """`env` with the `WARM_ENV_FIELDS` of the run directory `start` (its config.json's "env"), so
    that the networks `TrainConfig.init_from` gives a run see the observations they learned on."""
    path = Path(start) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"warm start: no config.json in {start} (the run that made its checkpoint)")
    own = json.loads(path.read_text())["env"]
    changes = {k: tuple(own[k]) if isinstance(own[k], list) else own[k] for k in WARM_ENV_FIELDS if k in own}
    return dataclasses.replace(env, **changes)


HUMAN_POLICY = Path("checkpoints/human/policy.pt")
"""The committed pi* (`dydex bc dagger`), which both profiles regularise toward (Eq. 13)."""


def paper_profile() -> TrainConfig:
    """The paper's Table "Hyperparameters" exactly (3x512 ELU, gamma 0.995, lambda 0.95, clip 0.2,
    lr 1e-4, 8 epochs, minibatch 4096, decimation 2), with its randomisation."""
    return TrainConfig(
        env=EnvConfig(num_envs=512, objects="train", decimation=2),
        algo=MAPPOConfig(human_policy=HUMAN_POLICY),
        profile="paper",
        iterations=10000,
    )


def cpu_profile() -> TrainConfig:
    """What trains best on a 2-core laptop (sizes chosen from measurements in docs/results.md)."""
    return TrainConfig(
        env=EnvConfig(num_envs=64, objects="train", decimation=2, randomization=RandomizationConfig()),
        algo=MAPPOConfig(
            hidden=(256, 256, 128),
            lr=3e-4,
            epochs=5,
            minibatch_size=1024,
            rollout_steps=32,
            init_std=0.3,
            lambda_reg=0.2,
            human_policy=HUMAN_POLICY,
        ),
        profile="cpu",
        iterations=20000,
        checkpoint_every=20,
        # One torch thread: the env's simulation threads and torch's OpenMP threads otherwise contend
        # for the 2 cores (measured: the update took 12 s per iteration with torch's default, 0.65 s with 1).
        torch_threads=1,
    )


PROFILES = {"paper": paper_profile, "cpu": cpu_profile}


def with_overrides(cfg: TrainConfig, **changes) -> TrainConfig:
    """A copy of `cfg` with top-level fields replaced (validation re-runs)."""
    return dataclasses.replace(cfg, **changes)


# ---------------------------------------------------------------------------- resuming a run

RESUME_OVERRIDES = (
    "iterations",
    "time_budget_s",
    "checkpoint_every",
    "keep_checkpoint_every",
    "torch_threads",
    "env.num_threads",
)
"""Fields a resumed run may change: how long it runs and how often it saves, and threads (the
results do not depend on them). Every other field must be the run's own for an exact resume."""
RESUME_IGNORED = ("resume", "run_name", "log_dir", "profile", "init_from", "init_agents")
"""Fields a resumed run does not use: its directory is `resume`, it does not warm-start again."""
RECORDED = ("world_size", "lambda_reg_effective", "resumed")
"""Keys of config.json that the trainer adds beside the config's fields."""


def load_run_config(run_dir: str | Path) -> TrainConfig:
    """The config a run was started with (its config.json), set to resume the run."""
    run_dir = Path(run_dir)
    path = run_dir / "config.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"TrainConfig.resume: no config.json in {run_dir} (not a dydex run directory)"
        )
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(data).__name__}")
    fields = {k: v for k, v in data.items() if k not in RECORDED} | {"resume": str(run_dir)}
    return from_jsonable(TrainConfig, fields, f"{path}")


def _flat(cfg: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out |= _flat(value, f"{prefix}{f.name}.")
        else:
            out[f"{prefix}{f.name}"] = value
    return out


def resume_changes(cfg: TrainConfig) -> dict[str, list]:
    """How `cfg` (with `resume` set) differs from the run's own config: {field: [run's, cfg's]},
    only fields of RESUME_OVERRIDES. Raises ValueError naming any other field that differs."""
    if cfg.resume is None:
        raise ValueError("resume_changes needs a config with TrainConfig.resume set")
    own, new = _flat(load_run_config(cfg.resume)), _flat(cfg)
    changes = {k: [own[k], new[k]] for k in own if own[k] != new[k] and k not in RESUME_IGNORED}
    refused = sorted(set(changes) - set(RESUME_OVERRIDES))
    if refused:
        shown = ", ".join(f"{k} ({changes[k][0]!r} -> {changes[k][1]!r})" for k in refused)
        raise ValueError(
            f"--resume {cfg.resume} continues the run with its own config.json; these settings differ from "
            f"it: {shown}. Only {', '.join(RESUME_OVERRIDES)} may change on resume"
        )
    return changes
