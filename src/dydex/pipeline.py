"""`dydex pipeline`: the shipped policies from nothing, one resumable stage after another.

    dydex pipeline --out runs/pipeline          # every stage; run it again to continue

Stages, each a library call of its own command, in `OUT/<stage>`:

    pi_star     `dydex bc dagger`: pi* from the scripted thrower (its teacher form), then
                `dydex bc eval --randomize` (bc_eval.json beside it)
    prior       `dydex experts distill`: both actors from the privileged experts, geometric f, with
                seeds seed ... seed + prior_seeds - 1 on each object set of `prior_objects`
                (the training objects with their larger copies: OUT/prior, then
                OUT/prior_seed<k>; the training objects: OUT/prior_train_seed<k>)
    ensemble    `dydex distill --feature-source geometric --teacher OUT/prior --teacher-ensemble
                OUT/prior_seed<k> ... OUT/prior_train_seed<k> ... --objects train_sized
                --action-filter 0.5 0.5 --checkpoint-action-filter 0.5 0.35`: one geometric pair
                from the priors' mean actions, by DAgger, its thrower's arm commands filtered as the
                catcher's, acting with the catcher's filter at 0.35
    catcher     `dydex experts distill --agents catcher --student-only thrower --init-from
                OUT/ensemble/checkpoint.pt --objects train_sized --action-filter 0.5 0.35`: the
                ensemble's catcher again from the privileged catcher, on its own thrower's throws,
                then twice more, each from the one before (`catcher_seeds`; OUT/catcher_pass<k>),
                and `dydex merge` of the three passes: one pair acting with their mean action
    mappo       (not run by default) `dydex train cpu --init-from prior`: human-regularised MAPPO
                (lambda_reg 0.2 toward pi_star), critics warmed up first, a low initial sigma
    rgb         `dydex distill --teacher <rgb_teacher> --action-filter 0.5 0.35
                --checkpoint-action-filter 0.5 0.35`: the RGB student by DAgger from the geometric
                pair (the catcher stage's merge), under its filters, starting from its networks; the
                encoder (`checkpoints/vision`) regresses the geometric features themselves, so the
                start already reads its inputs. `rgb_students` can make several students, from the
                merge's members, and merge them
    eval        `dydex eval` of the geometric pair (`geometric`) and of the RGB pair, training
                and unseen objects

The shipped policies are the catcher stage's pair (`checkpoints/mappo_cpu_geometric`) and its
RGB student (`checkpoints/mappo_rgb`): priors of the same recipe on other seeds differ by up to
15 points of success, and their mean action is better than any of them (docs/results.md).
MAPPO from the prior lost its successes within a few hundred iterations in every run measured,
so it is a stage to run, not a default.

A stage whose `DONE` file exists is skipped; one that was stopped continues where it stopped (each
command is resumable). `OUT/pipeline.json` records each stage's wall-clock, summed over sessions.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from dydex.experts.distill import ExpertDistillConfig
from dydex.policies.human_dagger import BCDaggerConfig
from dydex.rl.distill import DistillConfig
from dydex.serialize import write_json

STAGES = ("pi_star", "prior", "ensemble", "catcher", "mappo", "rgb", "eval")
DEFAULT_STAGES = ("pi_star", "prior", "ensemble", "catcher", "rgb", "eval")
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
    (`init_from`; the first from the ensemble), in OUT/catcher_pass<k>. OUT/catcher is their merge
    (`dydex merge`: one network that acts with their mean action), or the one pass's pair.
    Measured (seed 11, docs/results.md): the three passes alone 96.3 / 83.1, 95.4 / 88.0 and
    95.6 / 80.3 %, their mean action 97.2 / 87.3 %."""
    mappo_time_budget_s: float = 3600.0
    """Wall-clock of the MAPPO stage, seconds (summed over resumes)."""
    mappo_critic_warmup: int = 20
    """Iterations in which only the critics learn."""
    mappo_init_std: float = 0.01
    """The actors' sigma when MAPPO starts (`MAPPOConfig.warm_start_std`). Measured: at the prior's
    0.05 the exploration noise alone took the prior pair from 57 % to 0-5 % success (docs/results.md)."""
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


def _record(out: Path, stage: str, seconds: float) -> None:
    path = out / "pipeline.json"
    record = json.loads(path.read_text()) if path.is_file() else {}
    entry = record.get(stage, {"seconds": 0.0, "sessions": 0})
    entry = {"seconds": entry["seconds"] + seconds, "sessions": entry["sessions"] + 1}
    write_json(path, record | {stage: entry})


def stage_pi_star(cfg: PipelineConfig, out: Path) -> None:
    from dydex.policies.human import BCEvalConfig, eval_bc
    from dydex.policies.human_dagger import dagger_bc

    dagger_bc(dataclasses.replace(cfg.pi_star, out=out, seed=cfg.seed))
    print(eval_bc(BCEvalConfig(checkpoint=out / "policy.pt", randomize=True, seed=cfg.seed, out=out)))


def stage_prior(cfg: PipelineConfig, out: Path) -> None:
    from dydex.experts.distill import distill_experts

    for out_k, objects, seed in prior_runs(cfg):
        distill_experts(dataclasses.replace(cfg.prior, out=out_k, objects=objects, seed=seed))


def prior_runs(cfg: PipelineConfig) -> list[tuple[Path, str, int]]:
    """The priors as (run directory, object set, seed): on the first of `prior_objects` OUT/prior
    (seed `seed`), then OUT/prior_seed<k>; on another set OUT/prior_<set>_seed<k>."""
    runs = []
    for i, objects in enumerate(cfg.prior_objects):
        for seed in range(cfg.seed, cfg.seed + cfg.prior_seeds):
            if i > 0:
                name = f"prior_{objects}_seed{seed}"
            else:
                name = "prior" if seed == cfg.seed else f"prior_seed{seed}"
            runs.append((cfg.out / name, objects, seed))
    return runs


def stage_ensemble(cfg: PipelineConfig, out: Path) -> None:
    from dydex.rl.distill import distill

    first, *others = (run for run, _, _ in prior_runs(cfg))
    distill(
        dataclasses.replace(
            cfg.ensemble, teacher=first, teacher_ensemble=tuple(others), out=out, seed=cfg.seed
        )
    )


def stage_catcher(cfg: PipelineConfig, out: Path) -> None:
    from dydex.experts.distill import distill_experts
    from dydex.policies.ensemble import MergeConfig, merge

    passes = member_runs(cfg, "catcher", len(cfg.catcher_seeds))
    init = cfg.out / "ensemble"
    for run, seed in zip(passes, cfg.catcher_seeds, strict=True):
        distill_experts(
            dataclasses.replace(
                cfg.catcher,
                student_only=("thrower",),
                init_from=init / "checkpoint.pt",
                out=run,
                seed=cfg.seed + seed,
            )
        )
        init = run
    if len(passes) > 1:
        merge(MergeConfig(checkpoints=tuple(passes), out=out))


MEMBERS = {"catcher": "catcher_pass", "rgb": "rgb_student"}
"""The stages whose output is a merge of several runs, and their runs' directory prefix."""


def member_runs(cfg: PipelineConfig, stage: str, n: int) -> list[Path]:
    """The run directories of a merging stage's `n` members (`MEMBERS`): OUT/<stage> itself for
    one, else OUT/<prefix><k>, whose merge is OUT/<stage>."""
    if n == 1:
        return [cfg.out / stage]
    return [cfg.out / f"{MEMBERS[stage]}{k}" for k in range(1, n + 1)]


def mappo_config(cfg: PipelineConfig, out: Path):
    """The MAPPO stage's TrainConfig: the cpu profile warm-started from the prior's actors."""
    from dydex.rl.config import cpu_profile

    base = cpu_profile()
    prior_env = json.loads((cfg.out / "prior" / "config.json").read_text())["env"]
    algo = dataclasses.replace(
        base.algo,
        human_policy=cfg.out / "pi_star" / "policy.pt",
        lambda_reg=0.2,
        critic_warmup=cfg.mappo_critic_warmup,
        warm_start_std=cfg.mappo_init_std,
        lr=cfg.mappo_lr,
    )
    env = dataclasses.replace(
        base.env,
        num_envs=cfg.mappo_num_envs,
        feature_source=prior_env["feature_source"],
        action_filter=tuple(prior_env["action_filter"]),
        thrower_history=int(prior_env.get("thrower_history", 1)),
        catcher_history=int(prior_env.get("catcher_history", 1)),
        averaged=tuple(prior_env.get("averaged", ())),
        average_weight=float(prior_env.get("average_weight", 0.1)),
    )
    return dataclasses.replace(
        base,
        env=env,
        algo=algo,
        seed=cfg.seed,
        init_from=cfg.out / "prior" / "checkpoint.pt",
        iterations=cfg.mappo_iterations,
        time_budget_s=cfg.mappo_time_budget_s,
        log_dir=out.parent,
        run_name=out.name,
    )


def stage_mappo(cfg: PipelineConfig, out: Path) -> None:
    from dydex.rl.config import load_run_config
    from dydex.rl.trainer import train

    if (out / "checkpoint.pt").is_file():
        train(dataclasses.replace(load_run_config(out), time_budget_s=cfg.mappo_time_budget_s))
    else:
        train(mappo_config(cfg, out))


def stage_rgb(cfg: PipelineConfig, out: Path) -> None:
    from dydex.policies.ensemble import MergeConfig, merge
    from dydex.rl.distill import distill

    students = rgb_teachers(cfg)
    runs = member_runs(cfg, "rgb", len(students))
    for run, (teacher, others) in zip(runs, students, strict=True):
        distill(
            dataclasses.replace(cfg.rgb, teacher=teacher, teacher_ensemble=others, out=run, seed=cfg.seed)
        )
    if len(runs) > 1:
        merge(MergeConfig(checkpoints=tuple(runs), out=out))


def rgb_teachers(cfg: PipelineConfig) -> list[tuple[Path, tuple[Path, ...]]]:
    """Per RGB student, its teacher and teacher ensemble: where OUT/<rgb_teacher> is a merge (`dydex
    merge`), its members by `rgb_students` (0: the merged pair itself), so that each student starts
    from that network (its width); otherwise one student of OUT/<rgb_teacher>."""
    from dydex.eval.evaluate import run_config

    teacher = cfg.out / cfg.rgb_teacher
    members = [Path(m).parent for m in run_config(teacher).get("merge", {}).get("members", ())]
    if not members:
        return [(teacher, ())]
    if max(max(m) for m in cfg.rgb_students) > len(members):
        raise ValueError(
            f"PipelineConfig.rgb_students: {teacher} has {len(members)} members, got {cfg.rgb_students}"
        )
    pick = [teacher, *members]  # 0: the merged pair itself
    return [(pick[m[0]], tuple(pick[k] for k in m[1:])) for m in cfg.rgb_students]


def stage_eval(cfg: PipelineConfig, out: Path) -> None:
    from dydex.eval.evaluate import EvalConfig
    from dydex.eval.evaluate import run as run_eval

    runs = [
        ("geometric", cfg.out / cfg.geometric, cfg.eval_episodes),
        ("rgb", cfg.out / "rgb", cfg.rgb_eval_episodes),
    ]
    for name, checkpoint, episodes in runs:
        for objects in ("train", "unseen"):
            where = out / f"{name}_{objects}"
            if (where / "eval.json").is_file():
                continue
            ev = EvalConfig(
                checkpoint=checkpoint,
                objects=objects,
                episodes=episodes,
                envs_per_object=min(20, episodes),
                scripted_baseline=name == "geometric",
                seed=cfg.seed,
                human_policy=cfg.out / "pi_star" / "policy.pt",
                out=where,
            )
            print(run_eval(ev))


RUNNERS = {
    "pi_star": stage_pi_star,
    "prior": stage_prior,
    "ensemble": stage_ensemble,
    "catcher": stage_catcher,
    "mappo": stage_mappo,
    "rgb": stage_rgb,
    "eval": stage_eval,
}


def pipeline(cfg: PipelineConfig) -> str:
    """Run the chosen stages (skipping finished ones); returns a summary of what ran."""
    cfg.out.mkdir(parents=True, exist_ok=True)
    lines = []
    for stage in cfg.stages:
        out = cfg.out / stage
        if (out / "DONE").is_file():
            lines.append(f"{stage}: done before, skipped ({out})")
            continue
        start = time.perf_counter()
        try:
            RUNNERS[stage](cfg, out)
        finally:
            _record(cfg.out, stage, time.perf_counter() - start)
        if stage == "mappo" and not _mappo_finished(out, cfg.mappo_time_budget_s, cfg.mappo_iterations):
            lines.append(f"{stage}: stopped before its budget; run the command again to continue")
            break
        (out / "DONE").write_text(time.strftime("%Y-%m-%d %H:%M:%S\n"))
        lines.append(f"{stage}: done ({out})")
    return "\n".join(lines)


def _mappo_finished(out: Path, budget_s: float, iterations: int) -> bool:
    """Whether the MAPPO run used its time budget or its iterations (a signal stops it early)."""
    import csv

    path = out / "progress.csv"
    if not path.is_file():
        return False
    rows = list(csv.DictReader(path.open()))
    if not rows:
        return False
    return float(rows[-1]["charts/wall_clock_s"]) >= budget_s or int(rows[-1]["iteration"]) >= iterations
