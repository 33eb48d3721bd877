"""`dydex experts distill`: DAgger from the privileged expert pair into the pair's own observations.

    dydex experts distill --out runs/experts_dagger          # geometric f, randomisation on

The teacher is `ExpertPair` (the scripted thrower and catcher, which read the true simulation
state); the student is a pair of actors of the training checkpoint's format (`rl.mappo.Agent`,
the cpu profile's 256-256-128 ELU networks) that see only what the policies see: the thrower
(q_throw, p_target, f, and by default its last 3 observed q: `thrower_history`), the catcher
(q_catch, p_target, tau_f), paper Eq. 2-3, with the env's observation noise when randomisation is
on. Round k (`rl.distill.DAgger`) starts every env on a fresh episode (seeded by the round), lets
each env follow the experts with probability beta_k = beta_decay^k and the student otherwise,
labels every visited student observation with the experts' clean action (the thrower's before its
optional `action_noise`), and fits the student's mean by MSE, the learning rate falling from `lr`
to `lr_final` along a cosine within every round (a constant rate swung the student's success by
tens of points between rounds).
The thrower's expert throws in every episode (its beta is 1: DAgger on the student's own throws
made the student worse, docs/results.md), but in a share of them (`follow_through`) its student
takes over once the object is let go, so that the follow-through is learned on the student's own
states.

The result is a training checkpoint (`checkpoint.pt`, `config.json`) that `dydex eval` reads and
`dydex train --init-from` warm-starts MAPPO from; the critics are untrained. Crash-safe: each round
is written atomically, and the same command continues from the last finished round exactly, since
every round starts from its own seeded reset.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from dydex.demos.scripted import ScriptedThrowerConfig
from dydex.demos.thrower_config import teacher_config
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import AGENTS, HandoverEnv
from dydex.envs.layout import check_agents
from dydex.envs.privileged import PrivilegedState
from dydex.experts.catcher import ScriptedCatcherConfig
from dydex.experts.pair import ExpertPair
from dydex.rl.config import MAPPOConfig, TrainConfig, check_lr_schedule
from dydex.rl.distill import DAgger
from dydex.rl.mappo import Agent, AgentSpec
from dydex.serialize import to_jsonable


@dataclass
class ExpertDistillConfig:
    """DAgger of the privileged experts into a student pair on the policies' own observations."""

    out: Path = Path("runs/experts_dagger")
    """Run directory of the student (continued if it holds a checkpoint)."""
    feature_source: str = "geometric"
    """The student's feature source (f)."""
    objects: str = "train"
    """Objects of the distillation env."""
    num_envs: int = 72
    """Parallel envs (spread over the objects)."""
    rounds: int = 6
    """DAgger rounds."""
    steps_per_round: int = 180
    """Control steps rolled out per round (180: one 3 s episode per env)."""
    beta_decay: tuple[float, float] = (1.0, 0.5)
    """Per agent (thrower, catcher), beta_k = beta_decay^k: the share of envs in which that agent is
    the expert in round k. 1 is behaviour cloning on the experts' own episodes: measured, the
    thrower's student fell from 68 % to 10 % success when DAgger added its own states (docs/results.md)."""
    epochs: int = 30
    """Epochs over the aggregated dataset per round."""
    minibatch_size: int = 512
    """Samples per gradient step."""
    lr: float = 1e-3
    """Adam learning rate at the start of each round."""
    lr_final: float = 1e-4
    """Learning rate at the end of each round (cosine decay)."""
    seed: int = 0
    """Seed of the env, the experts' variability, the follower choice and the minibatches."""
    randomization: bool = True
    """Domain randomisation on while distilling (the observation noise included)."""
    feature_noise: str = "step"
    """RandomizationConfig.feature_noise of the distillation env (and of the checkpoint's env):
    "step", the paper's table read literally (the default), or "frame" (docs/results.md)."""
    action_filter: tuple[float, float] = (1.0, 0.35)
    """EnvConfig.action_filter of the distillation env (and of the checkpoint's env). The catcher's
    filter smooths the observation noise out of its student's arm commands: measured with the
    scripted thrower, randomisation on, its student caught 92 % with 0.5 and 37-58 % without; at
    0.35, with the catcher arriving early (`ScriptedCatcherConfig.arrive_early`), 94.0 / 95.8 %
    (docs/results.md)."""
    thrower_history: int = 4
    """EnvConfig.thrower_history of the distillation env (and of the checkpoint's env): frames of
    q_throw in the thrower's observation (1: the paper's Eq. 2). Measured with the privileged
    catcher (docs/results.md): 4 frames with `follow_through` 0.5 gave 78.7-85.6 % success against
    72.0-79.2 % with 1 frame; with 1 frame, DART-style noise on the teacher collapsed the student
    (4.6 %), with 4 it did not (75.9 %): the frames tell the wind-up from the swing."""
    catcher_history: int = 1
    """EnvConfig.catcher_history of the distillation env (and of the checkpoint's env): frames of
    q_catch in the catcher's observation (1: the paper's Eq. 3). Measured with the scripted thrower
    (docs/results.md): with the privileged catcher before it arrived early (study 3), 4 frames did
    not help its student (78.2 % against 83.3 %); with today's (study 20), catcher students
    distilled from nothing caught 98.1 % with 4 frames against 94.8 % with 1 (two training seeds,
    two evaluation seeds each), 96.6 against 92.5 % under the pairs' thrower filter (study 21);
    taken to rgb mode by one pass on the RGB thrower's throws, 4 frames did not beat 1 (study 21);
    distilled under the pairs' filter (0.5, 0.35), 1 / 4 / 8 frames 832 / 838 / 778 of 864 (study 23)."""
    command_obs: tuple[str, ...] = ()
    """EnvConfig.command_obs of the distillation env (and of the checkpoint's env): the agents that
    observe their last filtered arm command."""
    invert_filter: tuple[str, ...] = ()
    """Agents whose expert acts through the env's arm filter (`experts.pair.through_filter`): it
    moves as without the filter, and its labels are the commands that make it so (their student
    needs `command_obs` to tell them)."""
    averaged: tuple[str, ...] = ()
    """EnvConfig.averaged of the distillation env (and of the checkpoint's env): observation parts
    whose running average the students also see ("thrower.p_target", ...)."""
    off: tuple[str, ...] = ()
    """Randomisation terms of the distillation env (and of the checkpoint's env) fixed at nominal:
    "obs_noise" or a `RandomizationConfig` switch ("joint_damping", ...), as `dydex experts mix
    --off`: which term makes the teacher's labels hard to fit (benchmarks/label_fit.py)."""
    feature_history: int = 6
    """EnvConfig.history of the distillation env (and of the checkpoint's env): frames of f in the
    catcher's observation (6: the paper's tau_f). Measured (docs/results.md, study 23): 12 frames
    gave a catcher student from nothing 825 of 864 against 832 with 6."""
    noise_parts: tuple[str, ...] = ()
    """RandomizationConfig.obs_noise_parts of the distillation env (and of the checkpoint's env):
    the observation parts that get the per-step noise ("catcher.q", ...); empty: every part."""
    average_weight: float = 0.1
    """EnvConfig.average_weight of the distillation env (and of the checkpoint's env): w of the
    running averages, m_t = w o_t + (1 - w) m_{t-1}."""
    average_trend: float = 0.0
    """EnvConfig.average_trend of the distillation env (and of the checkpoint's env): b > 0 makes the
    averages alpha-beta trackers with gains (w, b) and shows their velocities too. Measured
    (docs/results.md, study 24): tracking catcher.q and catcher.tau_f (w 0.3, b 0.05) halves a
    catcher student's arm error on its labels and leaves its handovers where they were (832.7
    against 829.3 of 864 over three training seeds)."""
    hidden: tuple[int, ...] = (256, 256, 128)
    """Hidden sizes of the student's actors (and critics): the cpu training profile's. With
    `init_from`, the sizes of that checkpoint's networks instead (a `dydex merge` pair's too)."""
    init_std: float = 0.05
    """The student's sigma (normalised action units): MAPPO's exploration noise when it starts
    from this checkpoint."""
    agents: tuple[str, ...] = AGENTS
    """The agents that learn; the others are always the experts (the catcher alone: a catcher
    prior measured with the scripted thrower), or always their student (`student_only`)."""
    follow_through: float = 0.5
    """Share of episodes in which the thrower's student takes over from the expert once the expert
    has let go (2 control steps after its release step): labels on the student's own states of the
    follow-through and the rest after it, while the throw itself stays the expert's. Measured: a
    student cloned on expert episodes only drifts into its own torso after the release (unintended
    contact in 31-67 of 216-432 episodes); with 0.5 and 4 frames of q, 4-12 (docs/results.md)."""
    feature_input_noise: float = 0.0
    """Std of extra Gaussian noise on the students' f (thrower) and tau_f (catcher) inputs while
    fitting, drawn afresh for every minibatch (the labels stay clean; 0: none): teaches a student that
    f is as unreliable as it is. Measured for the thrower, 0.05: 84.3 / 78.0 % against 85.6 / 83.8 %
    without (docs/results.md), so the default is 0."""
    catch_weight: float = 1.0
    """Weight in the fit of the catcher's samples from the throw (the privileged catcher's
    intercept) to `catch_window` after its first contact, against 1 for the rest of the episode
    (the wait before the throw and the hold after it, most of the samples): 1 is the plain MSE.
    Measured (docs/results.md, study 20): 4 on an rgb-mode catcher pass, the pass alone beside the
    privileged thrower 96.1 / 94.7 % (seeds 11 / 12) against 96.1 / 94.0 % without it."""
    catch_window: float = 0.3
    """Seconds after the privileged catcher's first contact that `catch_weight` still applies."""
    lost_weight: float = 1.0
    """Weight in the fit of the samples of the episodes the learning students acted in throughout and
    lost, multiplied into their other weights once the episode ends (`rl.outcomes`; 1: the plain
    fit). progress.csv logs, per round, those episodes (`student_lost`) and the students' mean
    squared gap to the labels in lost and in held episodes (`gap_lost`, `gap_held`)."""
    init_from: Path | None = None
    """A checkpoint (`checkpoint.pt`) whose actors and normalisers start the student (None: fresh)."""
    student_only: tuple[str, ...] = ()
    """Agents that always act with the student's network (from `init_from`) and do not learn: a
    catcher learning on the throws of the thrower it will be paired with."""
    time_budget_s: float = 0.0
    """Stop after the round that passes this many seconds (0: no limit)."""
    torch_threads: int = 1
    """torch intra-op threads."""
    thrower: ScriptedThrowerConfig = field(default_factory=teacher_config)
    """The scripted thrower: by default its teacher form (`demos.thrower_config.teacher_config`)."""
    catcher: ScriptedCatcherConfig = field(default_factory=ScriptedCatcherConfig)
    """The scripted catcher."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"ExpertDistillConfig.seed must be >= 0, got {self.seed}")
        for name in ("num_envs", "rounds", "steps_per_round", "epochs", "minibatch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"ExpertDistillConfig.{name} must be >= 1, got {getattr(self, name)}")
        if len(self.beta_decay) != 2 or not all(0.0 <= b <= 1.0 for b in self.beta_decay):
            raise ValueError(
                f"ExpertDistillConfig.beta_decay must be two values in [0, 1] (thrower, catcher), "
                f"got {self.beta_decay}"
            )
        check_lr_schedule("ExpertDistillConfig", self.lr, self.lr_final)
        if self.time_budget_s < 0:
            raise ValueError(f"ExpertDistillConfig.time_budget_s must be >= 0, got {self.time_budget_s}")
        if not self.agents or set(self.agents) - set(AGENTS):
            raise ValueError(f"ExpertDistillConfig.agents must be among {AGENTS}, got {self.agents}")
        if set(self.student_only) - set(AGENTS) or set(self.student_only) & set(self.agents):
            raise ValueError(
                f"ExpertDistillConfig.student_only must be agents that do not learn, got {self.student_only}"
            )
        if self.student_only and self.init_from is None:
            raise ValueError("ExpertDistillConfig.student_only needs init_from (the students' networks)")
        check_agents("ExpertDistillConfig.invert_filter", self.invert_filter)
        if self.init_from is not None and not Path(self.init_from).is_file():
            raise ValueError(f"ExpertDistillConfig.init_from: no such checkpoint file {self.init_from}")
        if self.init_from is not None and not (Path(self.init_from).parent / "config.json").is_file():
            raise ValueError(
                f"ExpertDistillConfig.init_from: no config.json beside {self.init_from} (its networks' sizes)"
            )
        if not 0.0 <= self.follow_through <= 1.0:
            raise ValueError(
                f"ExpertDistillConfig.follow_through must be in [0, 1], got {self.follow_through}"
            )
        if self.feature_input_noise < 0:
            raise ValueError(
                f"ExpertDistillConfig.feature_input_noise must be >= 0, got {self.feature_input_noise}"
            )
        if not self.init_std > 0:
            raise ValueError(f"ExpertDistillConfig.init_std must be > 0, got {self.init_std}")
        RandomizationConfig().without(self.off, "ExpertDistillConfig.off")
        for name in ("catch_weight", "catch_window", "lost_weight"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ExpertDistillConfig.{name} must be > 0, got {getattr(self, name)}")

    def env_config(self) -> EnvConfig:
        """The distillation env (also the env recorded in the student's config.json)."""
        return EnvConfig(
            num_envs=self.num_envs,
            objects=self.objects,
            feature_source=self.feature_source,
            action_filter=self.action_filter,
            thrower_history=self.thrower_history,
            catcher_history=self.catcher_history,
            history=self.feature_history,
            averaged=self.averaged,
            average_weight=self.average_weight,
            average_trend=self.average_trend,
            command_obs=self.command_obs,
            randomization=RandomizationConfig(
                enabled=self.randomization, feature_noise=self.feature_noise, obs_noise_parts=self.noise_parts
            ).without(self.off, "ExpertDistillConfig.off"),
        )


class ExpertDistiller(DAgger):
    """One DAgger run from the expert pair (module doc)."""

    def __init__(self, cfg: ExpertDistillConfig) -> None:
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        self._setup(cfg)
        torch.manual_seed(cfg.seed)
        self.env = HandoverEnv(cfg.env_config(), seed=cfg.seed)
        self.env.reset(seed=cfg.seed)
        self.pair = ExpertPair(
            self.env, cfg.seed, thrower=cfg.thrower, catcher=cfg.catcher, invert_filter=cfg.invert_filter
        )
        self.takeover = np.zeros(cfg.num_envs, dtype=bool)
        """Per env, whether the thrower's student takes over after this episode's release."""
        algo = MAPPOConfig(hidden=cfg.hidden, init_std=cfg.init_std, lambda_reg=0.0)
        if cfg.init_from is not None:  # the start's widths, per agent (a merged pair's differ)
            from dydex.eval.evaluate import network_sizes

            algo = replace(algo, **network_sizes(Path(cfg.init_from)))
        state_dim = self.env.state_space.shape[0]
        self.student = {
            a: Agent(
                AgentSpec(
                    a, self.env.observation_spaces[a].shape[0], self.env.action_spaces[a].shape[0], state_dim
                ),
                algo,
            )
            for a in AGENTS
        }
        self.optimizers = {
            a: torch.optim.Adam(self.student[a].actor.net.parameters(), lr=cfg.lr) for a in AGENTS
        }
        train_cfg = TrainConfig(
            env=replace(cfg.env_config(), num_envs=cfg.num_envs), algo=algo, seed=cfg.seed, profile="experts"
        )
        if cfg.init_from is not None:
            from dydex.checkpoints import load

            blob = load(cfg.init_from, "ExpertDistillConfig.init_from")
            for a in AGENTS:
                self.student[a].load_state_dict(blob["agents"][a])
            self.keep_norm = True  # the students' normalisers come with their networks
        self.config = to_jsonable(train_cfg) | {"distill": to_jsonable(cfg), "teacher": "experts"}
        self.config["profile"] = "dagger from the privileged experts"
        if (self.out / "checkpoint.pt").exists():
            self._load()

    def start_round(self) -> None:
        # Fresh episodes and thrower variability per round: a resumed run repeats them exactly.
        seed = [self.cfg.seed, self.round]
        self.env.reset(seed=int(np.random.SeedSequence(seed).generate_state(1)[0]))
        self.pair.thrower.scripted.rng = np.random.default_rng(seed)
        self.pair.thrower.scripted.planned[:] = False

    def teacher_acts(self, agent: str, mask: np.ndarray) -> np.ndarray:
        if agent != "thrower" or self.cfg.follow_through == 0:
            return mask
        fresh = self.env.episode_length == 0  # every env at a round's start (`start_round`)
        self.takeover[fresh] = self.rng.random(int(fresh.sum())) < self.cfg.follow_through
        s = self.pair.thrower.scripted
        return mask & ~(self.takeover & (s.step_index >= s.release_step + 2))[:, None]

    def input_noise(self, agent: str) -> torch.Tensor | None:
        if self.cfg.feature_input_noise == 0:
            return None
        std = torch.zeros(self.env.observation_spaces[agent].shape[0], dtype=torch.float32)
        std[self.env.layout.features(agent)] = self.cfg.feature_input_noise
        return std

    def labels(self) -> dict[str, np.ndarray]:
        state = PrivilegedState.from_env(self.env)
        p = self.pair
        self._executed = p.command("thrower", p.thrower.act(state))
        return {
            "thrower": p.command("thrower", p.thrower.scripted.label.copy()),
            "catcher": p.command("catcher", p.catcher.act(state)),
        }

    def teacher_actions(self, labels: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {"thrower": self._executed, "catcher": labels["catcher"]}

    def sample_weights(self) -> dict[str, np.ndarray] | None:
        if self.cfg.catch_weight == 1.0:
            return None
        c, step = self.pair.catcher, self.env.episode_length
        catching = c.in_phase(step, "intercept") | c.in_phase(step, "brake", self.cfg.catch_window)
        return {"catcher": np.where(catching, self.cfg.catch_weight, 1.0)}


def distill_experts(cfg: ExpertDistillConfig) -> Path:
    """Run (or continue) the distillation; return the student's run directory."""
    return ExpertDistiller(cfg).run()
