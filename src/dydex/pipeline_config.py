"""`dydex pipeline`'s configuration: its stages and each stage's settings (`dydex.pipeline` runs them)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from dydex.experts.distill import ExpertDistillConfig
from dydex.policies.human_dagger import BCDaggerConfig
from dydex.rl.distill import DistillConfig

STAGES = ("pi_star", "prior", "ensemble", "catcher", "mappo", "rgb", "rgb_catcher", "eval")
DEFAULT_STAGES = ("pi_star", "prior", "ensemble", "catcher", "rgb", "rgb_catcher", "eval")
PAIRS = ("prior", "ensemble", "catcher", "mappo")
"""The stages whose output is a geometric pair."""


@dataclass
class PipelineConfig:
    """Reproduce the shipped policies: pi*, the experts' prior, MAPPO, the RGB student, evaluation."""

    out: Path = Path("runs/pipeline")
    """Folder of every stage's output (`OUT/<stage>`) and of pipeline.json."""
    stages: tuple[str, ...] = DEFAULT_STAGES
    """Stages to run, in order (a stage needs the earlier ones' outputs): any of `STAGES`."""
    rgb_teacher: str = "catcher"
    """The geometric pair the RGB students learn from: one of `PAIRS`."""
    geometric: str = "catcher"
    """The geometric pair the eval stage measures (the shipped one): one of `PAIRS`."""
    seed: int = 0
    """Seed of every stage."""
    pi_star: BCDaggerConfig = field(default_factory=BCDaggerConfig)
    """pi*'s training (its `out` is OUT/pi_star)."""
    prior: ExpertDistillConfig = field(default_factory=ExpertDistillConfig)
    """The experts' distillation (its `out` is OUT/prior)."""
    prior_seeds: int = 5
    """Priors distilled on each of `prior_objects`, with seeds seed, seed + 1, ...: the ensemble
    stage's teachers. Measured (docs/results.md), their mean action with the thrower's filter:
    3 priors 81.0 %, 5 86.1 %, 7 89.8 % success; the pair distilled from 7 was no better than from
    5 (87.1 against 89.0 %)."""
    prior_objects: tuple[str, ...] = ("train_sized", "train")
    """The object sets the priors are distilled on (`prior.objects`), `prior_seeds` on each: the
    first set's in OUT/prior and OUT/prior_seed<k>, another set's in OUT/prior_<set>_seed<k>. The
    training objects with their larger copies ("train_sized", docs/objects.md) and the training
    objects alone. Measured (docs/results.md, training / unseen objects): five on "train" gave a
    pair at 90.6 / 76.0 %, and adding five on "train_sized" 90.4 / 79.8 %; this recipe run from
    nothing, its "train" priors from another run of the same command, 91.1 / 75.7 %."""
    ensemble: DistillConfig = field(
        default_factory=lambda: DistillConfig(
            feature_source="geometric",
            objects="train_sized",
            num_envs=48,
            rounds=20,
            action_filter=(0.5, 0.5),
            checkpoint_action_filter=(0.5, 0.35),
        )
    )
    """The priors' ensemble into one geometric pair (its teachers are the priors, `out` OUT/ensemble),
    on the training objects and their larger copies (2 envs each). Its thrower's arm commands pass
    the 0.5 filter the catcher's do: the observation noise shakes a memoryless thrower's commands,
    and the filter took its success with the privileged catcher from 74.5 to 90.7 % (docs/results.md).
    The pair then acts with the catcher's filter at 0.35 (`checkpoint_action_filter`): chosen on
    seed 11 (92.8 against 89.6 % on the training objects, 82.9 against 82.6 % on the unseen ones)
    and measured on the evaluation seeds at 92.4 / 80.8 % against 90.4 / 79.8 %."""
    catcher: ExpertDistillConfig = field(
        default_factory=lambda: ExpertDistillConfig(
            agents=("catcher",), objects="train_sized", action_filter=(0.5, 0.35)
        )
    )
    """The ensemble's catcher distilled again from the privileged catcher, on the throws of the
    ensemble's own thrower, which it keeps (`student_only`; `init_from` OUT/ensemble, `out` the
    passes of `catcher_seeds`), in the env the pair acts in. The priors' catchers only ever saw the experts'
    throws. Measured (seed 11, docs/results.md): 96.3 / 83.1 % against the ensemble's 92.8 / 82.9 %."""
    catcher_seeds: tuple[int, ...] = (0, 0, 1)
    """The catcher stage's passes, by their seeds (added to `seed`), each from the one before
    (`init_from`; the first from the ensemble), in OUT/catcher_pass<k>. OUT/catcher_passes is their
    merge (`dydex merge`: one network that acts with their mean action), OUT/catcher itself without
    polishing passes; one pass is its own pair (OUT/catcher_pass1, or OUT/catcher without them).
    Measured (seed 11, docs/results.md): the three passes alone 96.3 / 83.1, 95.4 / 88.0 and
    95.6 / 80.3 %, their mean action 97.2 / 87.3 %."""
    catcher_polish_seeds: tuple[int, ...] = (2, 3)
    """Passes from the catcher passes' pair (OUT/catcher_passes, their merge, or the one pass) at
    the learning rates `catcher_polish_lr`, one per seed (added to `seed`), in
    OUT/catcher_polish<k>; OUT/catcher is the merge of that pair and these (the mean action of all
    of them). Empty: OUT/catcher is the passes' pair. Measured (docs/results.md, study 8; seeds
    11-13, 1,296 episodes per split): the three passes' merge 96.8 / 84.6 %, with the two polishing
    passes 97.5 / 88.0 %. The stages from nothing (study 16, seed 0, 200 per object): 96.7 / 90.0 %,
    the sugar box 72.5 %."""
    catcher_polish_lr: tuple[float, float] = (1e-4, 1e-5)
    """The polishing passes' learning rate at the start and the end of each round (the catcher
    stage's are 1e-3 and 1e-4)."""
    mappo_time_budget_s: float = 3600.0
    """Wall-clock of the MAPPO stage, seconds (summed over resumes)."""
    mappo_critic_warmup: int = 20
    """Iterations in which only the critics learn."""
    mappo_init_std: float = 0.01
    """The actors' sigma when MAPPO starts (`MAPPOConfig.warm_start_std`). Measured: at the prior's
    0.05 the exploration noise alone took the prior pair from 57 % to 0-5 % success (docs/results.md)."""
    mappo_desired_kl: float = 0.01
    """The actors' trust region in the MAPPO stage (`MAPPOConfig.desired_kl`; 0: a fixed rate).
    Measured (docs/results.md, Ablations): at a fixed 1e-4 every variant lost the start's throws
    at its first actor update."""
    mappo_anchor_coef: float = 1.0
    """Weight of KL(prior || pi) on both actors in the MAPPO stage (`MAPPOConfig.anchor_coef`: Eq.
    13's term toward the start; 0: off). Measured (docs/results.md, Ablations: two training seeds
    from `checkpoints/ablation_start`): with it the paper's method kept its start (95.9 / 88.4 %
    against 95.8 / 86.5 %, the mean of the seeds), without it fell to 35.4 / 33.7 %."""
    mappo_lr: float = 1e-4
    """MAPPO's learning rate (the paper's; the cpu profile's 3e-4 is for a start from scratch)."""
    mappo_num_envs: int = 64
    """Parallel envs of the MAPPO stage (the cpu profile's)."""
    mappo_iterations: int = 20000
    """Most MAPPO iterations (the time budget usually ends the stage first)."""
    rgb: DistillConfig = field(
        default_factory=lambda: DistillConfig(
            rounds=12,
            objects="train_sized",
            num_envs=48,
            action_filter=(0.5, 0.35),
            checkpoint_action_filter=(0.5, 0.35),
        )
    )
    """The RGB distillation (its teachers from OUT/<rgb_teacher>, `rgb_students`), on the objects
    the geometric pair learned on, under the filters its teacher acts and was last distilled under
    (the catcher stage's (0.5, 0.35))."""
    rgb_students: tuple[tuple[int, ...], ...] = ((0,),)
    """Where `rgb_teacher` is a merge (the catcher stage's), the RGB students by the members they
    learn from (1-based; 0 the merged pair itself): the first the student's teacher, whose network
    it starts from, the others its teacher ensemble (their mean action). Two or more students go
    in OUT/rgb_student<k>, and OUT/rgb is their merge. Measured with the mask-target encoder
    (docs/results.md): the students of the first pass and of the three passes' mean, 88.4 / 79.2
    and 92.8 / 78.5 % on seed 11, their merge ((1,), (2, 1, 3)) 92.1 / 79.4 %; with the geometric
    target, the merged pair's own student 95.6 / 83.8 % (seed 11, 432 episodes per split)."""
    rgb_polish_seeds: tuple[int, ...] = (2,)
    """Passes from the RGB pair (the student, or the students' merge) distilled again from the
    privileged catcher in rgb mode (the catcher stage's settings, `feature_source` "rgb", at the
    learning rates `catcher_polish_lr`), one per seed (added to `seed`), in OUT/rgb_polish<k>;
    OUT/rgb is the merge of that pair and these. The student is then OUT/rgb_student1 (its merge of
    several OUT/rgb_students). Empty: OUT/rgb is the students' pair. Measured (docs/results.md,
    study 10): the student and the seed-2 pass merged 96.4 / 87.4 % on seed 0, the student alone
    95.0 / 86.1 %; with a second pass (seed 3) 95.6 / 86.3 % on seed 11, against 94.2 / 90.3 %."""
    rgb_chain_seeds: tuple[int, ...] = (4,)
    """Passes after those of `rgb_polish_seeds`, each from the pass before it (the first from the
    last polishing pass, or from the students' pair without them), distilled from the privileged
    catcher in rgb mode on `rgb_chain_objects` (the polishing passes' settings otherwise), one per
    seed (added to `seed`), in OUT/rgb_chain<k>; they join OUT/rgb's merge. Measured
    (docs/results.md, study 13): with a pass on the training objects, seed 4, from the seed-2 pass,
    96.5 / 89.0 % over seeds 11-13 against 95.8 / 88.6 % without."""
    rgb_chain_objects: str = "train"
    """The object set of the `rgb_chain_seeds` passes: the training objects, where the RGB pair
    falls short of its goal."""
    rgb_catcher_prior: ExpertDistillConfig = field(
        default_factory=lambda: ExpertDistillConfig(
            agents=("catcher",),
            action_filter=(0.5, 0.35),
            averaged=("catcher.q", "catcher.tau_f"),
            average_weight=0.3,
            average_trend=0.05,
        )
    )
    """The rgb_catcher stage's start: a catcher distilled from nothing beside the privileged
    thrower (geometric f) under the pairs' filter (0.5, 0.35), its q and tau_f tracked beside the
    readings (alpha-beta trackers, w 0.3, b 0.05; `out` OUT/rgb_catcher_prior, about 3.3 min;
    docs/results.md, study 24's tB). Its `catcher_history`, averaged parts and gains are the
    stage's passes' (study 21: 4 frames did not beat 1 in rgb mode). Untracked and without the
    thrower's filter (the ExpertDistillConfig defaults) the stage gives 412 of 432 on seed 11
    against this start's 419 unscaled (study 24)."""
    rgb_catcher_seeds: tuple[int, ...] = (2, 3)
    """The rgb_catcher stage's passes, by their seeds (added to `seed`), each from the
    `rgb_catcher_prior` catcher beside OUT/rgb's thrower (`dydex pair`, OUT/rgb_catcher_pair):
    distilled from the privileged catcher in rgb mode on that thrower's throws, which it keeps (the
    catcher stage's settings and learning rates, on `rgb_chain_objects`), in
    OUT/rgb_catcher_pass<k>, merged. Seeds 2 and 3 are study 24's passes from tB (cB2, cB3).
    Measured from the untracked start (docs/results.md, studies 21 and 22; 48 episodes per object),
    seeds 0 and 1: the two passes 96.3 and
    93.8 % on seed 11's training objects, their mean action 96.8 / 88.1 % over seeds 11-13 (training
    / unseen objects; the RGB pair before it 96.5 / 89.0 %) and 96.8 / 88.1 % on seed 0 (100 per
    object; the pair before on the same machine 96.7 / 89.4 %); with two more passes (seeds 2, 3)
    417 of 432 on seed 11, the two 412 on the same machine; with those and the pair before's three
    catchers, 1,252 of 1,296 over seeds 11-13 against the two's 1,248."""
    rgb_catcher_arm_scale: float = 0.8
    """The scale s of the rgb_catcher stage's merged catcher's arm commands about the mean of the
    first pass's arm labels (`dydex scale`; OUT/rgb_catcher_merge is the merge; 1: the merge is
    OUT/rgb_catcher itself), in (0, 2]. Measured (docs/results.md, study 25; seed 11, 48 per
    object): on the merge of study 24's tracked passes 393 / 408 / 419 / 422 / 423 of 432 at s =
    1.25 / 1.1 / 1 / 0.9 / 0.8, at 0.9 1,270 of 1,296 over seeds 11-13 against 1,254 and the unseen
    objects at 87.4 %; at 0.8 1,268 and 89.4 %, on seed 0 97.0 / 89.8 % (100 per object):
    the committed RGB pair; on the untracked stage's catcher at 0.9, 416
    against 412."""
    rgb_pair: str | None = None
    """The RGB pair the eval stage measures: "rgb_catcher" (the RGB stage's thrower with the
    rgb_catcher stage's catcher) or "rgb" (the RGB stage's pair); None: "rgb_catcher" where that
    stage is among `stages`, else "rgb"."""
    eval_episodes: int = 200
    """Episodes per object of the geometric pair's evaluation."""
    rgb_eval_episodes: int = 100
    """Episodes per object of the RGB pair's evaluation."""

    def __post_init__(self) -> None:
        for name in ("rgb_teacher", "geometric"):
            if getattr(self, name) not in PAIRS:
                raise ValueError(f"PipelineConfig.{name} must be one of {PAIRS}, got {getattr(self, name)!r}")
        if not self.catcher_seeds or min(self.catcher_seeds) < 0:
            raise ValueError(
                f"PipelineConfig.catcher_seeds must be one or more seeds >= 0, got {self.catcher_seeds}"
            )
        if not self.rgb_catcher_seeds or min(self.rgb_catcher_seeds) < 0:
            raise ValueError(
                "PipelineConfig.rgb_catcher_seeds must be one or more seeds >= 0, "
                f"got {self.rgb_catcher_seeds}"
            )
        if not 0.0 < self.rgb_catcher_arm_scale <= 2.0:
            raise ValueError(
                f"PipelineConfig.rgb_catcher_arm_scale must be in (0, 2], got {self.rgb_catcher_arm_scale}"
            )
        if self.rgb_pair not in (None, "rgb", "rgb_catcher"):
            raise ValueError(f"PipelineConfig.rgb_pair must be 'rgb' or 'rgb_catcher', got {self.rgb_pair!r}")
        for name in ("catcher_polish_seeds", "rgb_polish_seeds", "rgb_chain_seeds"):
            if min(getattr(self, name), default=0) < 0:
                raise ValueError(f"PipelineConfig.{name} must be seeds >= 0, got {getattr(self, name)}")
        from dydex.assets.objects import ObjectSpecError, resolve_objects

        try:
            resolve_objects(self.rgb_chain_objects)
        except ObjectSpecError as exc:
            raise ValueError(f"PipelineConfig.rgb_chain_objects: {exc}") from None
        lr, lr_final = self.catcher_polish_lr
        if not 0 < lr_final <= lr:
            raise ValueError(
                "PipelineConfig.catcher_polish_lr must be (lr, lr_final) with 0 < lr_final <= lr, "
                f"got {self.catcher_polish_lr}"
            )
        if self.prior_seeds < 1:
            raise ValueError(f"PipelineConfig.prior_seeds must be >= 1, got {self.prior_seeds}")
        if not self.prior_objects or len(set(self.prior_objects)) != len(self.prior_objects):
            raise ValueError(
                "PipelineConfig.prior_objects must be one or more distinct object sets, "
                f"got {self.prior_objects}"
            )
        unknown = [s for s in self.stages if s not in STAGES]
        if unknown:
            raise ValueError(f"PipelineConfig.stages must be among {STAGES}, got {unknown}")
        if self.seed < 0:
            raise ValueError(f"PipelineConfig.seed must be >= 0, got {self.seed}")
        for name in ("mappo_desired_kl", "mappo_anchor_coef"):
            if getattr(self, name) < 0:
                raise ValueError(f"PipelineConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.mappo_time_budget_s <= 0:
            raise ValueError(
                f"PipelineConfig.mappo_time_budget_s must be > 0 s, got {self.mappo_time_budget_s}"
            )
        if not self.rgb_students or any(not m or min(m) < 0 for m in self.rgb_students):
            raise ValueError(
                "PipelineConfig.rgb_students must be one or more non-empty tuples of members >= 0, "
                f"got {self.rgb_students}"
            )
        if self.eval_episodes < 1 or self.rgb_eval_episodes < 1:
            raise ValueError("PipelineConfig.eval_episodes and rgb_eval_episodes must be >= 1")
