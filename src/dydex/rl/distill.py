"""`dydex distill`: DAgger from a teacher policy pair on privileged (geometric) features into a
student pair that sees f from rendered head-camera images (the `rgb` feature source).

    dydex distill --teacher checkpoints/mappo_cpu_geometric --out runs/distill_rgb

The teacher acts on `HandoverEnv.privileged_observations()` (the same observations with f from the
exact geometric source), the student on the env's own observations (f from the frozen pretrained
encoder on the rendered 96 px frames). Round k of DAgger (Ross et al. 2011) rolls out
`steps_per_round` control steps in which each env follows the teacher with probability beta_k
(beta_0 = 1, then beta_k = beta_decay^k) and the student otherwise, labels every visited student
observation with the teacher's mean action (clipped to the action bounds, as the env does), adds
it to the aggregated dataset, and fits the student's mean to the labels (MSE) for `epochs` epochs.
The student starts as a copy of the teacher (networks and critic) with its observation
normaliser refitted on the first round's data; its sigma is the teacher's. With `student_init` it
starts from that checkpoint instead (an RGB student of an earlier teacher, of its own widths,
normalisers kept): a wider teacher is then taught to a network of the shipped size. The result
is a training checkpoint (`checkpoint.pt`, `config.json`) that `dydex eval`, `dydex train
--init-from` (RL fine-tuning) and `dydex demo` read.

Crash-safe: after each round the student, its optimisers, the generators, the env and the dataset
are written atomically; running the same command again continues from the last finished round.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dydex.envs.handover import AGENTS, HandoverEnv
from dydex.rl.config import check_lr_schedule
from dydex.rl.outcomes import EpisodeOutcomes
from dydex.runs import RunLogger, atomic_write, save_checkpoint
from dydex.serialize import to_jsonable, write_json


@dataclass
class DistillConfig:
    """DAgger distillation of a geometric-feature policy pair into an RGB-feature one."""

    teacher: Path = Path("checkpoints/mappo_cpu_geometric")
    """Run directory (or checkpoint file) of the teacher, trained on geometric features."""
    teacher_ensemble: tuple[Path, ...] = ()
    """Further teachers (same env and observations, e.g. the same recipe on other seeds): the labels
    are the mean of every teacher's clipped action, and the student starts from `teacher`."""
    student_init: Path | None = None
    """A checkpoint whose actors, critics and normalisers start the student instead of a copy of
    the teacher: one observing the student's env (feature source, histories), of its own widths.
    None: the teacher's copy."""
    out: Path = Path("runs/distill_rgb")
    """Run directory of the student (continued if it holds a checkpoint)."""
    feature_source: str = "rgb"
    """The student's feature source."""
    objects: str = "train"
    """Objects of the distillation env."""
    num_envs: int = 36
    """Parallel envs (spread over the objects)."""
    rounds: int = 20
    """DAgger rounds."""
    steps_per_round: int = 90
    """Control steps rolled out per round (all envs)."""
    beta_decay: float = 0.5
    """beta_k = beta_decay^k: the share of envs that follow the teacher in round k."""
    epochs: int = 10
    """Epochs over the aggregated dataset per round."""
    minibatch_size: int = 512
    """Samples per gradient step."""
    lr: float = 3e-4
    """Adam learning rate of the student actors at the start of each round."""
    lr_final: float = 3e-5
    """Learning rate at the end of each round (cosine decay, `round_schedule`): measured, with a
    constant rate the student's success swung by tens of points from one round to the next, so
    that which round the run ended on decided the result (docs/results.md)."""
    seed: int = 0
    """Seed of the env, the teacher/student choice and the minibatches."""
    randomization: bool = True
    """Domain randomisation on while distilling."""
    action_filter: tuple[float, float] | None = None
    """EnvConfig.action_filter (thrower, catcher) of the student's env, and so of its checkpoint;
    None: the teacher's. Measured: a 0.5 filter on the thrower's arm commands takes the ensemble's
    students from 75.0 to 80.1 % before any retraining (docs/results.md)."""
    checkpoint_action_filter: tuple[float, float] | None = None
    """EnvConfig.action_filter written into the student's checkpoint (config.json), the env it is
    evaluated, exported, shown and taught in, where that differs from the one it was distilled
    under (None: the same). Measured: the ensemble's student distilled under (0.5, 0.5) and run
    under (0.5, 0.35) succeeds in 92.4 / 80.8 % against 90.4 / 79.8 %, while the same student
    distilled under (0.5, 0.35) lost on the unseen objects (docs/results.md)."""
    time_budget_s: float = 0.0
    """Stop after the round that passes this many seconds (0: no limit)."""
    torch_threads: int = 1
    """torch intra-op threads (rendering and the encoder share the cores)."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"DistillConfig.seed must be >= 0, got {self.seed}")
        for name in ("num_envs", "rounds", "steps_per_round", "epochs", "minibatch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"DistillConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.beta_decay <= 1.0:
            raise ValueError(f"DistillConfig.beta_decay must be in [0, 1], got {self.beta_decay}")
        check_lr_schedule("DistillConfig", self.lr, self.lr_final)
        if self.student_init is not None and not Path(self.student_init).exists():
            raise ValueError(f"DistillConfig.student_init: no such checkpoint {self.student_init}")
        if self.time_budget_s < 0:
            raise ValueError(f"DistillConfig.time_budget_s must be >= 0, got {self.time_budget_s}")
        for name in ("action_filter", "checkpoint_action_filter"):
            weights = getattr(self, name)
            if weights is not None and (len(weights) != 2 or not all(0.0 < w <= 1.0 for w in weights)):
                raise ValueError(
                    f"DistillConfig.{name} must be two weights (thrower, catcher) in (0, 1], got {weights}"
                )


def round_schedule(optimizer: torch.optim.Optimizer, lr: float, lr_final: float, steps: int):
    """A cosine learning rate from `lr` (the first of `steps` optimiser steps) to `lr_final` (the
    last), restarted every round. Call its `step()` after each optimiser step."""
    for group in optimizer.param_groups:
        group["lr"] = group["initial_lr"] = lr
    return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(steps - 1, 1), eta_min=lr_final)


def imitation_loss(pred: torch.Tensor, label: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """MSE between actions and labels, each sample's mean squared error weighted by `w` (normalised
    by their sum) where one is given. Shapes: (n, d), (n, d), (n,) -> ()."""
    if w is None:
        return torch.mean((pred - label) ** 2)
    return torch.sum(w * torch.mean((pred - label) ** 2, dim=1)) / torch.sum(w)


class DAgger:
    """Rounds of DAgger into a student actor pair: roll out, label, aggregate, fit, save.

    A subclass sets `env`, `student` (agent -> `rl.mappo.Agent`, the actors learn), `optimizers`
    and `config` (the run's config.json) and implements `labels()`: the teacher's actions at the
    env's current state, clipped to the action bounds. `cfg` needs the fields of `DistillConfig`
    that the loop reads (rounds, steps_per_round, beta_decay, epochs, minibatch_size, lr, seed,
    time_budget_s, out) and may set `lr_final`: the learning rate then falls from `lr` to it along
    a cosine within every round (constant without it).
    """

    env: HandoverEnv
    student: dict
    optimizers: dict[str, torch.optim.Optimizer]
    config: dict

    def _setup(self, cfg) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.data = {f"{a}_{k}": [] for a in AGENTS for k in ("obs", "label", "weight")}
        self.round = 0
        self.elapsed = 0.0
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)

    def labels(self) -> dict[str, np.ndarray]:
        """The teacher's clipped actions for the coming step, per agent. Shape: (num_envs, act_dim)."""
        raise NotImplementedError

    def teacher_actions(self, labels: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """What the teacher executes where it acts (default: its labels)."""
        return labels

    def input_noise(self, agent: str) -> torch.Tensor | None:
        """Per observation entry, the std of Gaussian noise added to `agent`'s student inputs in every
        minibatch (fresh draws; the labels stay clean), or None (default: none)."""
        return None

    def sample_weights(self) -> dict[str, np.ndarray] | None:
        """Per agent, the fit's weights of the samples `labels()` just labelled, (num_envs,); None: 1."""
        return None

    def start_round(self) -> None:
        """Called before each round's rollout (a subclass may start fresh episodes)."""

    # ------------------------------------------------------------------ one round

    def collect(self, beta: float | dict[str, float]) -> dict[str, float]:
        """Roll out one round; aggregate (student obs, teacher label). Returns episode statistics:
        all episodes, and those in which the student acted throughout (`student_success_rate`), and
        what those came to (`rl.outcomes`: lost ones weighed by `cfg.lost_weight` where it is set)."""
        env = self.env
        learners = getattr(self.cfg, "agents", AGENTS)
        student_only = getattr(self.cfg, "student_only", ())
        # One coin per env for both agents (a float beta), or one per agent (a dict of them).
        groups = [(tuple(AGENTS), beta)] if not isinstance(beta, dict) else [((a,), beta[a]) for a in AGENTS]
        follow: dict[str, np.ndarray] = {}
        for names, b in groups:
            coin = self.rng.random(env.num_envs) < b
            follow |= dict.fromkeys(names, coin)
        episodes = hits = successes = student_episodes = student_successes = 0
        taught = [a for a in learners if a not in student_only]
        outcomes = EpisodeOutcomes(self.data, taught, env.num_envs, getattr(self.cfg, "lost_weight", 1.0))
        for _ in range(self.cfg.steps_per_round):
            own = env.last_obs
            labels = self.labels()
            weights = self.sample_weights() or {}
            teacher = self.teacher_actions(labels)
            actions, gaps = {}, []
            with torch.no_grad():
                for a in AGENTS:
                    mine = self.student[a].actor(torch.as_tensor(own[a], dtype=torch.float32)).numpy()
                    gaps += [mine - labels[a]] if a in taught else []
                    self.data[f"{a}_obs"].append(own[a].astype(np.float32))
                    self.data[f"{a}_label"].append(labels[a].astype(np.float32))
                    self.data[f"{a}_weight"].append(weights.get(a, np.ones(env.num_envs)).astype(np.float32))
                    teacher_acts = (follow[a][:, None] | (a not in learners)) & (a not in student_only)
                    teacher_acts = self.teacher_acts(a, teacher_acts)
                    actions[a] = np.where(teacher_acts, teacher[a], mine).astype(np.float64)
            outcomes.record(gaps)
            _, _, _, _, info = env.step(actions)
            done = info["done"]
            if done.any():
                episodes += int(done.sum())
                hits += int(info["hit"][done].sum())
                successes += int(info["success"][done].sum())
                by_students = done & ~np.any([follow[a] for a in taught], axis=0)
                student_episodes += int(by_students.sum())
                student_successes += int(info["success"][by_students].sum())
                outcomes.finish(done, by_students, info["success"])
                # A finished env draws its next followers for the new episode.
                for names, b in groups:
                    follow[names[0]][done] = self.rng.random(int(done.sum())) < b
        n, ns = max(episodes, 1), student_episodes
        rates = {"hit_rate": hits / n, "success_rate": successes / n, "student_episodes": ns}
        rates["student_success_rate"] = student_successes / ns if ns else float("nan")
        return {"episodes": episodes} | rates | outcomes.stats()

    def teacher_acts(self, agent: str, mask: np.ndarray) -> np.ndarray:
        """Hook: where `agent`'s teacher acts on this step, given the round's coins (`mask`,
        Shape: (num_envs, 1)); the default keeps them."""
        return mask

    def fit(self) -> dict[str, float]:
        """Epochs of MSE between the student's mean and the teacher's labels, per agent; each
        sample's squared error weighted by its `sample_weights` where they are not all 1."""
        losses = {}
        lr_final = getattr(self.cfg, "lr_final", None)
        for a in getattr(self.cfg, "agents", AGENTS):
            obs = torch.as_tensor(np.concatenate(self.data[f"{a}_obs"]))
            label = torch.as_tensor(np.concatenate(self.data[f"{a}_label"]))
            weight = torch.as_tensor(np.concatenate(self.data[f"{a}_weight"]))
            weighted = bool((weight != 1.0).any())
            actor = self.student[a].actor
            if self.round == 0 and not getattr(self, "keep_norm", False):
                # The student's observations are distributed differently from the teacher's.
                actor.obs_norm.mean.copy_(obs.double().mean(0))
                actor.obs_norm.var.copy_(obs.double().var(0))
                actor.obs_norm.count.fill_(float(len(obs)))
            optimizer = self.optimizers[a]
            mb = self.cfg.minibatch_size
            schedule = None
            if lr_final is not None:
                steps_in_round = self.cfg.epochs * -(-len(obs) // mb)
                schedule = round_schedule(optimizer, self.cfg.lr, lr_final, steps_in_round)
            total, steps = 0.0, 0
            noise = self.input_noise(a)
            for _ in range(self.cfg.epochs):
                order = torch.randperm(len(obs), generator=self.generator)
                for start in range(0, len(obs), mb):
                    idx = order[start : start + mb]
                    x = obs[idx]
                    if noise is not None:
                        x = x + torch.randn(x.shape, generator=self.generator) * noise
                    loss = imitation_loss(actor(x), label[idx], weight[idx] if weighted else None)
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
                    if schedule is not None:
                        schedule.step()
                    total, steps = total + loss.item(), steps + 1
            losses[f"{a}_mse"] = total / max(steps, 1)
            with torch.no_grad():
                losses[f"{a}_mse_final"] = torch.mean((actor(obs) - label) ** 2).item()
        return losses

    def run(self) -> Path:
        from tqdm import tqdm

        cfg = self.cfg
        start = time.perf_counter() - self.elapsed
        bar = tqdm(total=cfg.rounds, initial=self.round, desc="DAgger rounds", dynamic_ncols=True)
        # Rows past the last saved round (a run killed between its log and its save) are dropped.
        self.logger = RunLogger(self.out, step_key="round", tensorboard=False, keep_until=self.round)
        while self.round < cfg.rounds:
            decay = cfg.beta_decay
            beta = (
                {a: d**self.round for a, d in zip(AGENTS, decay, strict=True)}
                if isinstance(decay, tuple | list)
                else decay**self.round
            )
            self.start_round()
            stats = self.collect(beta)
            losses = self.fit()
            self.round += 1
            self.elapsed = time.perf_counter() - start
            row = {
                **({f"beta_{a}": b for a, b in beta.items()} if isinstance(beta, dict) else {"beta": beta}),
                "samples": sum(len(x) for x in self.data["thrower_obs"]),
                "wall_clock_s": self.elapsed,
            }
            row |= stats | losses
            self.logger.log(self.round, row)
            self._save()
            bar.update(1)
            mse = {k: v for k, v in losses.items() if k.endswith("_mse_final")}
            bar.set_postfix(mse=" ".join(f"{v:.4f}" for v in mse.values()), hit=f"{stats['hit_rate']:.2f}")
            if cfg.time_budget_s and self.elapsed >= cfg.time_budget_s:
                break
        bar.close()
        self.logger.close()
        return self.out

    # ------------------------------------------------------------------ files

    def _save(self) -> None:
        write_json(self.out / "config.json", self.config)
        data = {k: np.concatenate(v) for k, v in self.data.items()}
        atomic_write(self.out / "dataset.npz", lambda f: np.savez(f, **data))
        ckpt = {
            "agents": {a: self.student[a].state_dict() for a in AGENTS},
            "optimizers": {a: o.state_dict() for a, o in self.optimizers.items()},
            "round": self.round,
            "elapsed": self.elapsed,
            "rng": self.rng.bit_generator.state,
            "generator": self.generator.get_state(),
            "env": self.env.state_dict(),
        }
        save_checkpoint(ckpt, self.out)

    def _load(self) -> None:
        from dydex.checkpoints import load

        ckpt = load(self.out / "checkpoint.pt", "distillation checkpoint")
        for a in AGENTS:
            self.student[a].load_state_dict(ckpt["agents"][a])
            self.optimizers[a].load_state_dict(ckpt["optimizers"][a])
        self.round, self.elapsed = ckpt["round"], ckpt["elapsed"]
        self.rng.bit_generator.state = ckpt["rng"]
        self.generator.set_state(ckpt["generator"])
        self.env.load_state_dict(ckpt["env"])
        if self.env.last_obs is None:
            self.env.reset(seed=self.cfg.seed)
        if not (self.out / "dataset.npz").is_file():
            raise FileNotFoundError(
                f"{self.out} holds a checkpoint but no dataset.npz: a distillation continues only in its own "
                "run directory (committed checkpoints keep the networks, not the aggregated labels)"
            )
        data = np.load(self.out / "dataset.npz")
        ones = {f"{a}_weight": np.ones(len(data[f"{a}_obs"]), np.float32) for a in AGENTS}  # older datasets
        self.data = {k: [data[k] if k in data else ones[k]] for k in self.data}


class Distiller(DAgger):
    """DAgger from a teacher checkpoint on privileged observations (see the module doc)."""

    def __init__(self, cfg: DistillConfig) -> None:
        from dydex.envs.layout import layout_for
        from dydex.eval.evaluate import (
            checkpoint_file,
            load_agents,
            network_sizes,
            run_config,
            run_env_config,
        )

        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        self._setup(cfg)
        teacher_file = checkpoint_file(cfg.teacher)
        self.teacher_config = run_config(teacher_file)
        if self.teacher_config["algo"]["algo"] != "mappo":
            raise ValueError("DistillConfig.teacher must be a mappo run (two agents)")
        # The teacher's env (action filter, target box, randomisation ranges) with the student's f.
        filters = {} if cfg.action_filter is None else {"action_filter": tuple(cfg.action_filter)}
        env_cfg = run_env_config(
            teacher_file,
            randomization=cfg.randomization,
            num_envs=cfg.num_envs,
            objects=cfg.objects,
            feature_source=cfg.feature_source,
            **filters,
        )
        self.env = HandoverEnv(env_cfg, seed=cfg.seed)
        self.teacher, _ = load_agents(teacher_file, self.env)
        self.ensemble = [self.teacher]
        for extra in cfg.teacher_ensemble:
            other = checkpoint_file(extra)
            theirs = layout_for(run_env_config(other)).spans()["obs"]
            if theirs != self.env.layout.spans()["obs"]:
                raise ValueError(
                    f"DistillConfig.teacher_ensemble: {extra} observes {theirs}, the teacher "
                    f"{cfg.teacher} {self.env.layout.spans()['obs']}"
                )
            self.ensemble.append(load_agents(other, self.env)[0])
        self.student = {a: copy.deepcopy(self.teacher[a]).train() for a in AGENTS}
        config = copy.deepcopy(self.teacher_config)
        if cfg.student_init is not None:
            self.student = self._student_from(cfg.student_init)
            config["algo"] |= network_sizes(checkpoint_file(cfg.student_init))
            self.keep_norm = True  # its normalisers were fitted on the student's observations
        self.optimizers = {
            a: torch.optim.Adam(self.student[a].actor.net.parameters(), lr=cfg.lr) for a in AGENTS
        }
        config["env"] = to_jsonable(self.env.cfg)
        if cfg.checkpoint_action_filter is not None:
            config["env"]["action_filter"] = list(cfg.checkpoint_action_filter)
        config["distill"] = to_jsonable(cfg)
        config["profile"] = f"dagger from {cfg.teacher}"
        self.config = config
        if (self.out / "checkpoint.pt").exists():
            self._load()
        else:
            self.env.reset(seed=cfg.seed)

    def _student_from(self, checkpoint: Path) -> dict:
        """The agents of `checkpoint`, which must observe what the student's env gives."""
        from dydex.envs.layout import layout_for
        from dydex.eval.evaluate import checkpoint_file, load_agents, run_env_config

        file = checkpoint_file(checkpoint)
        env_cfg = run_env_config(file)
        theirs = (env_cfg.feature_source, layout_for(env_cfg).spans()["obs"])
        mine = (self.env.cfg.feature_source, self.env.layout.spans()["obs"])
        if theirs != mine:
            raise ValueError(
                f"DistillConfig.student_init: {checkpoint} observes {theirs}, the student's env {mine}"
            )
        return {a: agent.train() for a, agent in load_agents(file, self.env)[0].items()}

    def labels(self) -> dict[str, np.ndarray]:
        privileged = self.env.privileged_observations()
        with torch.no_grad():
            # The env clips actions to [-1, 1]: the clipped mean is what the teacher does.
            obs = {a: torch.as_tensor(privileged[a], dtype=torch.float32) for a in AGENTS}
            return {
                a: torch.stack([t[a].actor(obs[a]).clamp(-1.0, 1.0) for t in self.ensemble]).mean(0).numpy()
                for a in AGENTS
            }


def distill(cfg: DistillConfig) -> Path:
    """Run (or continue) a DAgger distillation; return the student's run directory."""
    return Distiller(cfg).run()
