"""`dydex bc dagger`: pi* trained by DAgger with the scripted thrower as the expert.

pi* cloned from recorded demonstrations only ever saw the demonstrated states; in closed loop it
drifts off them within a few steps, and its throws then miss (0 % within 5 cm of p_target). DAgger
(Ross et al. 2011) labels the states pi* itself visits: round k starts every env on a fresh,
seeded episode, lets each env follow the scripted thrower with probability
beta_k = beta_decay^k and pi*'s mean otherwise, labels every step's o* = (q_throw, p_target,
p_obj) with the scripted thrower's clean action there (its plan's velocity plus its position
feedback, the release re-aimed from the measured state), and fits pi*'s mean to the aggregated
labels by MSE, the learning rate falling from `lr` to `lr_final` along a cosine within each round.
The network, its input standardisation and its sigma are the paper's pi* (`policies.human`);
sigma is the RMS residual of pi*'s mean on each round's fresh labels before it fits them (states
it has not been trained on), floored at `min_std`. The catcher holds still, as in the
demonstrations; randomisation (observation and action noise included) is on by default.

    dydex bc dagger --out out/bc_dagger
    dydex bc eval --checkpoint out/bc_dagger --randomize --out out/bc_dagger

Crash-safe: each round is written atomically; the same command continues after the last finished
round, exactly, since every round starts from its own seeded reset.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dydex.demos.scripted import ScriptedThrower, ScriptedThrowerConfig
from dydex.demos.thrower_config import teacher_config
from dydex.envs.layout import DEFAULT_LAYOUT
from dydex.policies.human import ACTION_DIM, CHECKPOINT, CONFIG, OBS_DIM, HumanPolicy, HumanPolicyConfig
from dydex.rl.config import check_lr_schedule
from dydex.rl.distill import round_schedule
from dydex.runs import RunLogger, atomic_save, atomic_write
from dydex.serialize import to_jsonable, write_json

NOISY = DEFAULT_LAYOUT.human.spans()["p_target"][1]
"""The leading entries of o* that the env's observation noise reaches: q_throw and p_target."""
STATE = "dagger_state.pt"
DATASET = "dagger_dataset.npz"


@dataclass
class BCDaggerConfig:
    """Train pi* by DAgger with the scripted thrower as the expert (module doc)."""

    out: Path = Path("out/bc_dagger")
    """Output folder: policy.pt and config.json (as `dydex bc train` writes them), the DAgger state."""
    objects: str = "train"
    """Objects thrown."""
    num_envs: int = 144
    """Parallel envs. Measured (randomisation on, the 0.5 filter, 90 throws; docs/results.md): 72
    envs and 6 rounds (77,760 labels) 64 % of throws within 5 cm, 72 and 12 rounds 74 %, 144 and
    12 rounds (311,040 labels, 40 epochs) 81 %."""
    rounds: int = 12
    """DAgger rounds."""
    steps_per_round: int = 180
    """Control steps per round (180: one 3 s episode per env)."""
    beta_decay: float = 1.0
    """beta_k = beta_decay^k: the share of envs following the scripted thrower in round k (1:
    behaviour cloning on the expert's own episodes, fresh ones every round; measured, the states
    a clock-free student visits made the thrower's imitation worse, docs/results.md)."""
    epochs: int = 40
    """Epochs over the aggregated labels per round."""
    minibatch_size: int = 512
    """Steps per Adam update."""
    input_noise: float = 0.0
    """Std of Gaussian noise added to pi*'s q_throw and p_target inputs (raw units, the entries the
    env's observation noise reaches; p_obj is the true position) in every minibatch, fresh draws,
    the labels clean (0: none): a penalty on how strongly pi*'s action follows those inputs, so
    that less of the per-step observation noise passes into its commands. Measured, 0.02 (the
    noise's own size): 58.9 % of throws within 5 cm against 81.1 % without (docs/results.md,
    study 9), so the default is 0."""
    lr: float = 1e-3
    """Adam learning rate at the start of each round."""
    lr_final: float = 1e-4
    """Learning rate at the end of each round (cosine decay)."""
    randomize: bool = True
    """Domain randomisation on (observation and action noise included)."""
    action_filter: float = 0.5
    """The thrower's weight in `EnvConfig.action_filter`: its arm commands pass the low-pass filter
    cmd_t = w a_t + (1 - w) cmd_{t-1} (1: none, the paper's Eq. 1), as the shipped pairs' do, so
    that the per-step observation noise does not pass straight into the arm's velocity commands.
    Measured (6 rounds, randomisation on, 90 throws): 64 % of throws within 5 cm against 48.9 %
    without it. pi* is `bc eval`ed under the same filter (its config.json keeps it)."""
    checkpoint_action_filter: float | None = 0.25
    """The thrower's filter weight written into config.json as the one pi* acts under (`dydex bc
    eval` and `policies.human.acting_action_filter` read it), where it differs from the one it
    was trained under (`action_filter`; None: the same). Training does not read it. Measured
    with the committed pi* (trained under 0.5; seeds 11-13, 270 throws each, docs/results.md
    study 9): within 5 cm 77.0 % under 0.5, 86.3 % under 0.35, 88.9 % under 0.3, 93.0 % under
    0.25, 88.5 % under 0.2."""
    seed: int = 0
    """Seed of the env, the thrower's variability, the follower choice and the minibatches."""
    time_budget_s: float = 0.0
    """Stop after the round that passes this many seconds (0: no limit)."""
    num_threads: int = 1
    """torch CPU threads."""
    policy: HumanPolicyConfig = field(default_factory=lambda: HumanPolicyConfig(hidden=(256, 256, 128)))
    """The network: three hidden layers (on the same labels, 47 % of throws within 5 cm against 17 %
    with two, randomisation off)."""
    thrower: ScriptedThrowerConfig = field(default_factory=teacher_config)
    """The expert: the scripted thrower's teacher form (`demos.thrower_config.teacher_config`)."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"BCDaggerConfig.seed must be >= 0, got {self.seed}")
        for name in ("num_envs", "rounds", "steps_per_round", "epochs", "minibatch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"BCDaggerConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.beta_decay <= 1.0:
            raise ValueError(f"BCDaggerConfig.beta_decay must be in [0, 1], got {self.beta_decay}")
        check_lr_schedule("BCDaggerConfig", self.lr, self.lr_final)
        if self.input_noise < 0:
            raise ValueError(f"BCDaggerConfig.input_noise must be >= 0, got {self.input_noise}")
        if self.time_budget_s < 0:
            raise ValueError(f"BCDaggerConfig.time_budget_s must be >= 0, got {self.time_budget_s}")
        if not 0.0 < self.action_filter <= 1.0:
            raise ValueError(f"BCDaggerConfig.action_filter must be in (0, 1], got {self.action_filter}")
        acting = self.checkpoint_action_filter
        if acting is not None and not 0.0 < acting <= 1.0:
            raise ValueError(f"BCDaggerConfig.checkpoint_action_filter must be in (0, 1], got {acting}")
        if self.num_threads < 0:
            raise ValueError(f"BCDaggerConfig.num_threads must be >= 0, got {self.num_threads}")


class HumanDagger:
    """One DAgger run of pi* (module doc)."""

    def __init__(self, cfg: BCDaggerConfig) -> None:
        from dydex.demos.evaluate import make_env

        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        torch.manual_seed(cfg.seed)
        self.cfg = cfg
        self.env = make_env(
            cfg.objects, cfg.num_envs, cfg.randomize, 0, cfg.seed, action_filter=cfg.action_filter
        )
        self.expert = ScriptedThrower(self.env, cfg.thrower, seed=cfg.seed)
        self.policy = HumanPolicy(cfg.policy)
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=cfg.lr)
        self.rng = np.random.default_rng(cfg.seed)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.obs: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []
        self.round, self.elapsed = 0, 0.0
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        if (self.out / STATE).exists():
            self._load()

    def o_star(self) -> np.ndarray:
        """o* of every env from its (noisy) thrower observation and the object's position."""
        from dydex.demos.dataset import o_star

        part = self.env.layout.obs["thrower"]
        obs = self.env.last_obs["thrower"]
        return o_star(part.read(obs, "q"), part.read(obs, "p_target"), self.env.object_pos)

    def collect(self, beta: float) -> dict[str, float]:
        """One round: every env one fresh episode, following the expert with probability beta."""
        env, cfg = self.env, self.cfg
        seed = [cfg.seed, self.round]
        env.reset(seed=int(np.random.SeedSequence(seed).generate_state(1)[0]))
        self.expert.rng = np.random.default_rng(seed)
        self.expert.planned[:] = False
        follow = self.rng.random(env.num_envs) < beta
        hold = env.hold_action()["catcher"]
        obs, labels = [], []
        for _ in range(cfg.steps_per_round):
            x = self.o_star()
            executed = self.expert.act()
            obs.append(x.astype(np.float32))
            labels.append(self.expert.label.astype(np.float32))
            mine = self.policy.act(x)
            action = np.where(follow[:, None], executed, mine)
            env.step({"thrower": action, "catcher": hold})
        x, y = np.concatenate(obs), np.concatenate(labels)
        with torch.no_grad():  # pi*'s error on states it has not fitted yet (its sigma)
            residual = self.policy(torch.as_tensor(x)) - torch.as_tensor(y)
        self.obs.append(x)
        self.labels.append(y)
        return {
            "followed_expert": float(follow.mean()),
            "fresh_mse": float((residual**2).mean()),
            "fresh_rms": residual.pow(2).mean(0).sqrt().numpy(),
        }

    def fit(self) -> float:
        cfg, policy = self.cfg, self.policy
        x = torch.as_tensor(np.concatenate(self.obs))
        y = torch.as_tensor(np.concatenate(self.labels))
        if self.round == 0:
            policy.obs_mean.copy_(x.mean(0))
            policy.obs_std.copy_(x.std(0, unbiased=False).clamp_min(1e-3))
        steps = cfg.epochs * -(-len(x) // cfg.minibatch_size)
        schedule = round_schedule(self.optimizer, cfg.lr, cfg.lr_final, steps)
        noise = torch.zeros(x.shape[1])
        noise[:NOISY] = cfg.input_noise
        for _ in range(cfg.epochs):
            for batch in torch.randperm(len(x), generator=self.generator).split(cfg.minibatch_size):
                inputs = x[batch]
                if cfg.input_noise:
                    inputs = inputs + torch.randn(inputs.shape, generator=self.generator) * noise
                loss = ((policy(inputs) - y[batch]) ** 2).mean()
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                schedule.step()
        with torch.no_grad():
            return float(((policy(x) - y) ** 2).mean())

    def run(self) -> Path:
        from tqdm import tqdm

        cfg = self.cfg
        start = time.perf_counter() - self.elapsed
        log = RunLogger(self.out, step_key="round", tensorboard=False, keep_until=self.round)
        bar = tqdm(total=cfg.rounds, initial=self.round, desc="pi* DAgger rounds", dynamic_ncols=True)
        while self.round < cfg.rounds:
            beta = cfg.beta_decay**self.round
            stats = self.collect(beta)
            if self.round > 0:  # round 0's residual is the untrained network's
                self.policy.std.copy_(torch.as_tensor(stats["fresh_rms"]).clamp_min(cfg.policy.min_std))
            mse = self.fit()
            self.round += 1
            self.elapsed = time.perf_counter() - start
            row = {
                "beta": beta,
                "samples": int(sum(len(v) for v in self.obs)),
                "fresh_mse": stats["fresh_mse"],
                "train_mse": mse,
                "wall_clock_s": self.elapsed,
            }
            log.log(self.round, row)
            self._save(row)
            bar.update(1)
            bar.set_postfix(fresh=f"{stats['fresh_mse']:.4f}", train=f"{mse:.4f}")
            if cfg.time_budget_s and self.elapsed >= cfg.time_budget_s:
                break
        bar.close()
        log.close()
        return self.out / CHECKPOINT

    def _save(self, row: dict) -> None:
        atomic_save(self.policy.state_dict(), self.out / CHECKPOINT)
        data = {"obs": np.concatenate(self.obs), "labels": np.concatenate(self.labels)}
        atomic_write(self.out / DATASET, lambda f: np.savez(f, **data))
        state = {
            "optimizer": self.optimizer.state_dict(),
            "round": self.round,
            "elapsed": self.elapsed,
            "rng": self.rng.bit_generator.state,
            "generator": self.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
        }
        atomic_save(state, self.out / STATE)
        resolved = {
            "dagger": to_jsonable(self.cfg),
            "policy": to_jsonable(self.cfg.policy),
            "obs_dim": OBS_DIM,
            "action_dim": ACTION_DIM,
            "rounds": self.round,
            "steps": {"train": row["samples"]},
            "final": {"round": self.round, "train_mse": row["train_mse"], "val_mse": row["fresh_mse"]},
            "std": self.policy.std.tolist(),
            "std_from": "RMS residual on each round's fresh labels before fitting them",
            "seconds": self.elapsed,
        }
        write_json(self.out / CONFIG, resolved)

    def _load(self) -> None:
        from dydex.checkpoints import load

        self.policy.load_state_dict(load(self.out / CHECKPOINT, "pi* checkpoint", weights_only=True))
        state = load(self.out / STATE, "pi* DAgger state")
        self.optimizer.load_state_dict(state["optimizer"])
        self.round, self.elapsed = state["round"], state["elapsed"]
        self.rng.bit_generator.state = state["rng"]
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        data = np.load(self.out / DATASET)
        self.obs, self.labels = [data["obs"]], [data["labels"]]


def dagger_bc(cfg: BCDaggerConfig) -> Path:
    """Run (or continue) pi*'s DAgger; returns the checkpoint's path."""
    return HumanDagger(cfg).run()
