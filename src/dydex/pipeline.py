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
                and `dydex merge` of the three passes (OUT/catcher_passes: one pair acting with
                their mean action); then two passes from that merge at a tenth of the learning rate
                (`catcher_polish_seeds`; OUT/catcher_polish<k>), merged with it into OUT/catcher
    mappo       (not run by default) `dydex train cpu --init-from prior`: human-regularised MAPPO
                (lambda_reg 0.2 toward pi_star), critics warmed up first, a low initial sigma
    rgb         `dydex distill --teacher <rgb_teacher> --action-filter 0.5 0.35
                --checkpoint-action-filter 0.5 0.35`: the RGB student by DAgger from the geometric
                pair (the catcher stage's merge), under its filters, starting from its networks; the
                encoder (`checkpoints/vision`) regresses the geometric features themselves, so the
                start already reads its inputs. `rgb_students` can make several students, from the
                merge's members, and merge them. Then a pass from the student distilled from the
                privileged catcher in rgb mode (`rgb_polish_seeds`, the catcher stage's polishing
                settings; OUT/rgb_polish<k>) and a pass from that one on the training objects
                (`rgb_chain_seeds`, `rgb_chain_objects`; OUT/rgb_chain<k>), merged with it into
                OUT/rgb
    rgb_catcher `dydex experts distill --agents catcher`: a catcher from nothing beside the
                privileged thrower (OUT/rgb_catcher_prior), `dydex pair` of it with OUT/rgb's
                thrower (OUT/rgb_catcher_pair), passes from that pair distilled from the privileged
                catcher in rgb mode on the RGB thrower's throws (`rgb_catcher_seeds`, the catcher
                stage's settings, `--objects train`; OUT/rgb_catcher_pass<k>), and their merge:
                OUT/rgb_catcher, the RGB pair (`rgb_pair`); with `rgb_catcher_arm_scale` other
                than 1 the merge is OUT/rgb_catcher_merge and OUT/rgb_catcher its copy with the
                catcher's arm commands scaled (`dydex scale`)
    eval        `dydex eval` of the geometric pair (`geometric`) and of the RGB pair (`rgb_pair`),
                training and unseen objects

The shipped policies come from these stages: the geometric pair (`checkpoints/mappo_cpu_geometric`)
is the mean of two runs of the catcher stage on the thrower of an earlier ensemble (`dydex merge
--flatten`): one from that ensemble's catcher, one from the catcher of this recipe run from nothing
(docs/results.md, studies 16 and 18); the RGB pair (`checkpoints/mappo_rgb`) is the rgb_catcher
stage on the pair of the rgb stage run on an earlier geometric pair (its thrower; studies 13, 21, 22,
24 and 25). Priors of the same recipe on other seeds differ by up to 15 points of
success, and their mean action is better than any of them (docs/results.md).
MAPPO from the prior lost its successes within a few hundred iterations in every run measured
without the anchor to its start; anchored (`mappo_anchor_coef`), MAPPO from a distilled pair kept
that pair and did not improve on it (docs/results.md, Ablations), so it is a stage to run, not a
default.

A stage whose `DONE` file exists is skipped; one that was stopped continues where it stopped (each
command is resumable). `OUT/pipeline.json` records each stage's wall-clock, summed over sessions.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from dydex.pipeline_config import DEFAULT_STAGES, PAIRS, STAGES, PipelineConfig
from dydex.serialize import write_json

__all__ = ["DEFAULT_STAGES", "PAIRS", "STAGES", "PipelineConfig", "pipeline"]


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

    passes, base, polish = catcher_runs(cfg)

    def catcher_pass(run: Path, init: Path, seed: int, **changes) -> None:
        distill_experts(
            dataclasses.replace(
                cfg.catcher,
                student_only=("thrower",),
                init_from=init / "checkpoint.pt",
                out=run,
                seed=cfg.seed + seed,
                **changes,
            )
        )

    init = cfg.out / "ensemble"
    for run, seed in zip(passes, cfg.catcher_seeds, strict=True):
        catcher_pass(run, init, seed)
        init = run
    if len(passes) > 1:
        merge(MergeConfig(checkpoints=tuple(passes), out=base))
    lr, lr_final = cfg.catcher_polish_lr
    for run, seed in zip(polish, cfg.catcher_polish_seeds, strict=True):
        catcher_pass(run, base, seed, lr=lr, lr_final=lr_final)
    if polish:
        merge(MergeConfig(checkpoints=(base, *polish), out=out))


def catcher_runs(cfg: PipelineConfig) -> tuple[list[Path], Path, list[Path]]:
    """The catcher stage's run directories: its passes, the pair they make (their merge, or the one
    pass) and the polishing passes from that pair, whose merge with it is OUT/catcher. Without
    polishing passes the passes' pair is OUT/catcher itself."""
    polish = [cfg.out / f"catcher_polish{k}" for k in range(1, len(cfg.catcher_polish_seeds) + 1)]
    n = len(cfg.catcher_seeds)
    if not polish:
        passes = member_runs(cfg, "catcher", n)
        return passes, cfg.out / "catcher", []
    passes = [cfg.out / f"catcher_pass{k}" for k in range(1, n + 1)]
    return passes, cfg.out / "catcher_passes" if n > 1 else passes[0], polish


MEMBERS = {"catcher": "catcher_pass", "rgb": "rgb_student", "rgb_catcher": "rgb_catcher_pass"}
"""The stages whose output is a merge of several runs, and their runs' directory prefix."""


def member_runs(cfg: PipelineConfig, stage: str, n: int) -> list[Path]:
    """The run directories of a merging stage's `n` members (`MEMBERS`): OUT/<stage> itself for
    one, else OUT/<prefix><k>, whose merge is OUT/<stage>."""
    if n == 1:
        return [cfg.out / stage]
    return [cfg.out / f"{MEMBERS[stage]}{k}" for k in range(1, n + 1)]


def mappo_config(cfg: PipelineConfig, out: Path):
    """The MAPPO stage's TrainConfig: the cpu profile warm-started from the prior's actors."""
    from dydex.rl.config import cpu_profile, warm_env

    base = cpu_profile()
    algo = dataclasses.replace(
        base.algo,
        human_policy=cfg.out / "pi_star" / "policy.pt",
        lambda_reg=0.2,
        critic_warmup=cfg.mappo_critic_warmup,
        warm_start_std=cfg.mappo_init_std,
        lr=cfg.mappo_lr,
        desired_kl=cfg.mappo_desired_kl,
        anchor_coef=cfg.mappo_anchor_coef,
    )
    env = warm_env(dataclasses.replace(base.env, num_envs=cfg.mappo_num_envs), cfg.out / "prior")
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
    from dydex.experts.distill import distill_experts
    from dydex.policies.ensemble import MergeConfig, merge
    from dydex.rl.distill import distill

    students = rgb_teachers(cfg)
    runs, base, polish, chain = rgb_runs(cfg, len(students))
    for run, (teacher, others) in zip(runs, students, strict=True):
        distill(
            dataclasses.replace(cfg.rgb, teacher=teacher, teacher_ensemble=others, out=run, seed=cfg.seed)
        )
    if len(runs) > 1:
        merge(MergeConfig(checkpoints=tuple(runs), out=base))
    lr, lr_final = cfg.catcher_polish_lr

    def rgb_pass(run: Path, init: Path, seed: int, **changes) -> None:
        distill_experts(
            dataclasses.replace(
                cfg.catcher,
                feature_source="rgb",
                student_only=("thrower",),
                init_from=init / "checkpoint.pt",
                out=run,
                seed=cfg.seed + seed,
                lr=lr,
                lr_final=lr_final,
                **changes,
            )
        )

    for run, seed in zip(polish, cfg.rgb_polish_seeds, strict=True):
        rgb_pass(run, base, seed)
    init = polish[-1] if polish else base
    for run, seed in zip(chain, cfg.rgb_chain_seeds, strict=True):
        rgb_pass(run, init, seed, objects=cfg.rgb_chain_objects)
        init = run
    if polish or chain:
        merge(MergeConfig(checkpoints=(base, *polish, *chain), out=out))


def rgb_runs(cfg: PipelineConfig, students: int) -> tuple[list[Path], Path, list[Path], list[Path]]:
    """The RGB stage's run directories: its students, the pair they make (their merge, or the one
    student), the passes from that pair and the chained passes after them, whose merge with it is
    OUT/rgb. Without passes the students' pair is OUT/rgb itself."""
    polish = [cfg.out / f"rgb_polish{k}" for k in range(1, len(cfg.rgb_polish_seeds) + 1)]
    chain = [cfg.out / f"rgb_chain{k}" for k in range(1, len(cfg.rgb_chain_seeds) + 1)]
    if not polish and not chain:
        return member_runs(cfg, "rgb", students), cfg.out / "rgb", [], []
    runs = [cfg.out / f"rgb_student{k}" for k in range(1, students + 1)]
    return runs, cfg.out / "rgb_students" if students > 1 else runs[0], polish, chain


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


PRIOR_MEMORY = ("catcher_history", "averaged", "average_weight", "average_trend")
"""What the rgb_catcher stage's passes take from its prior: what the catcher's observation keeps of
earlier steps (frames of q, averaged or tracked parts), so that they read as the prior does."""


def stage_rgb_catcher(cfg: PipelineConfig, out: Path) -> None:
    from dydex.experts.distill import distill_experts
    from dydex.policies.ensemble import MergeConfig, merge
    from dydex.policies.pairing import PairConfig, pair
    from dydex.policies.scaling import ScaleConfig, scale

    prior, paired = cfg.out / "rgb_catcher_prior", cfg.out / "rgb_catcher_pair"
    distill_experts(dataclasses.replace(cfg.rgb_catcher_prior, out=prior, seed=cfg.seed))
    if not (paired / "checkpoint.pt").is_file():
        pair(PairConfig(thrower=cfg.out / "rgb", catcher=prior, out=paired))
    scaled = cfg.rgb_catcher_arm_scale != 1.0
    runs = member_runs(cfg, "rgb_catcher", len(cfg.rgb_catcher_seeds))
    if scaled and len(runs) == 1:
        runs = [cfg.out / "rgb_catcher_pass1"]  # OUT/rgb_catcher is its scaled copy
    for run, seed in zip(runs, cfg.rgb_catcher_seeds, strict=True):
        distill_experts(
            dataclasses.replace(
                cfg.catcher,
                feature_source="rgb",
                objects=cfg.rgb_chain_objects,
                **{k: getattr(cfg.rgb_catcher_prior, k) for k in PRIOR_MEMORY},
                student_only=("thrower",),
                init_from=paired / "checkpoint.pt",
                out=run,
                seed=cfg.seed + seed,
            )
        )
    merged = cfg.out / "rgb_catcher_merge" if scaled else out
    if len(runs) > 1:
        merge(MergeConfig(checkpoints=tuple(runs), out=merged))
    if scaled:  # the merge's arm commands scaled about the first pass's labels' mean
        start = merged if len(runs) > 1 else runs[0]
        scale(ScaleConfig(checkpoint=start, about=runs[0], scale=cfg.rgb_catcher_arm_scale, out=out))


def rgb_pair(cfg: PipelineConfig) -> str:
    """The stage whose output is the RGB pair the eval stage measures (`PipelineConfig.rgb_pair`)."""
    if cfg.rgb_pair is not None:
        return cfg.rgb_pair
    return "rgb_catcher" if "rgb_catcher" in cfg.stages else "rgb"


def stage_eval(cfg: PipelineConfig, out: Path) -> None:
    from dydex.eval.evaluate import EvalConfig
    from dydex.eval.evaluate import run as run_eval

    runs = [
        ("geometric", cfg.out / cfg.geometric, cfg.eval_episodes),
        ("rgb", cfg.out / rgb_pair(cfg), cfg.rgb_eval_episodes),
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
    "rgb_catcher": stage_rgb_catcher,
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
