"""`dydex pipeline`: the stages run in order on each other's outputs, finished ones are skipped."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dydex.demos.scripted import ScriptedThrowerConfig
from dydex.experts.distill import ExpertDistillConfig
from dydex.pipeline import (
    PipelineConfig,
    catcher_runs,
    mappo_config,
    member_runs,
    pipeline,
    prior_runs,
    rgb_pair,
    rgb_runs,
    rgb_teachers,
)
from dydex.policies.human_dagger import BCDaggerConfig
from dydex.rl.config import load_run_config
from dydex.rl.distill import DistillConfig


def _cfg(out) -> PipelineConfig:
    small = dict(objects="cube", num_envs=2, rounds=1, steps_per_round=12, epochs=1, minibatch_size=8)
    thrower = ScriptedThrowerConfig(rehearsals=1)
    return PipelineConfig(
        out=out,
        stages=("pi_star", "prior", "ensemble", "catcher", "mappo", "rgb", "rgb_catcher"),
        pi_star=BCDaggerConfig(**small, thrower=thrower),
        prior=ExpertDistillConfig(**small, thrower=thrower),
        prior_seeds=2,
        prior_objects=("cube",),
        ensemble=DistillConfig(
            feature_source="geometric",
            objects="cube",
            num_envs=2,
            rounds=1,
            steps_per_round=6,
            epochs=1,
            minibatch_size=8,
        ),  # fmt: skip
        catcher=ExpertDistillConfig(**small, thrower=thrower, agents=("catcher",), action_filter=(0.5, 0.35)),
        mappo_num_envs=4,
        mappo_iterations=2,
        mappo_critic_warmup=1,
        rgb=DistillConfig(
            objects="cube", num_envs=2, rounds=1, steps_per_round=6, epochs=1, minibatch_size=8
        ),
        rgb_chain_objects="cube",
        rgb_catcher_prior=ExpertDistillConfig(
            **small, thrower=thrower, agents=("catcher",), averaged=("catcher.tau_f",), average_trend=0.05
        ),
        rgb_catcher_arm_scale=0.9,
    )


def test_stages_chain_and_finished_ones_are_skipped(tmp_path, monkeypatch):
    # The pi* evaluation is its own command's business (tests/experts): one throw here.
    import dydex.policies.human as human

    real = human.BCEvalConfig
    monkeypatch.setattr(
        human, "BCEvalConfig", lambda **kw: real(**kw, objects="cube", episodes_per_object=1, num_envs=1)
    )
    cfg = _cfg(tmp_path)
    report = pipeline(cfg)
    stages = ["pi_star", "prior", "ensemble", "catcher", "mappo", "rgb", "rgb_catcher"]
    assert [line.split(":")[0] for line in report.splitlines()] == stages
    for stage in stages:
        assert (tmp_path / stage / "DONE").is_file()
    # Two priors on seeds 0 and 1; the ensemble's student learned from both.
    seeds = [
        json.loads((tmp_path / d / "config.json").read_text())["distill"]["seed"]
        for d in ("prior", "prior_seed1")
    ]
    assert seeds == [0, 1]
    ens = json.loads((tmp_path / "ensemble" / "config.json").read_text())["distill"]
    assert ens["teacher"] == str(tmp_path / "prior") and ens["teacher_ensemble"] == [
        str(tmp_path / "prior_seed1")
    ]
    assert ens["feature_source"] == "geometric"
    # The catcher stage's passes kept the ensemble's thrower and learned their catcher from the
    # expert on its throws, each from the one before; the stage's pair is their merge.
    passes = [tmp_path / f"catcher_pass{k}" for k in (1, 2, 3)]
    runs = [json.loads((p / "config.json").read_text())["distill"] for p in passes]
    assert [r["init_from"] for r in runs] == [
        str(p / "checkpoint.pt") for p in (tmp_path / "ensemble", *passes[:2])
    ]
    assert [r["seed"] for r in runs] == [0, 0, 1]
    assert all(r["agents"] == ["catcher"] and r["student_only"] == ["thrower"] for r in runs)
    base = tmp_path / "catcher_passes"
    merged = json.loads((base / "config.json").read_text())
    assert merged["merge"]["members"] == [str(p / "checkpoint.pt") for p in passes]
    assert merged["merge"]["kept"] == ["thrower"]  # the passes' one thrower, one member wide
    # Two polishing passes from the passes' merge, at the polishing learning rates and their own
    # seeds; the stage's pair is the merge of the passes' merge and them.
    polish = [tmp_path / f"catcher_polish{k}" for k in (1, 2)]
    runs = [json.loads((p / "config.json").read_text())["distill"] for p in polish]
    assert [r["init_from"] for r in runs] == [str(base / "checkpoint.pt")] * 2
    assert [(r["seed"], r["lr"], r["lr_final"]) for r in runs] == [(2, 1e-4, 1e-5), (3, 1e-4, 1e-5)]
    assert all(r["agents"] == ["catcher"] and r["student_only"] == ["thrower"] for r in runs)
    final = json.loads((tmp_path / "catcher" / "config.json").read_text())["merge"]
    assert final["members"] == [str(p / "checkpoint.pt") for p in (base, *polish)]
    assert final["kept"] == ["thrower"]
    assert catcher_runs(dataclasses.replace(cfg, catcher_polish_seeds=())) == (
        passes,
        tmp_path / "catcher",
        [],
    )
    assert catcher_runs(dataclasses.replace(cfg, catcher_seeds=(0,))) == (
        [passes[0]],
        passes[0],
        polish,
    )
    # By default one RGB student learns from the merge itself; listed members give one student
    # each (the first its teacher and start, the rest its ensemble); a pair that is no merge
    # teaches one student.
    assert rgb_teachers(cfg) == [(tmp_path / "catcher", ())]  # the default: the merge's own student
    members = dataclasses.replace(cfg, rgb_students=((1,), (2, 1, 3)))
    assert rgb_teachers(members) == [(base, ()), (polish[0], (base, polish[1]))]
    assert rgb_teachers(dataclasses.replace(cfg, rgb_teacher="ensemble")) == [(tmp_path / "ensemble", ())]
    assert member_runs(cfg, "rgb", 2) == [tmp_path / "rgb_student1", tmp_path / "rgb_student2"]
    assert member_runs(cfg, "rgb", 1) == [tmp_path / "rgb"]
    assert member_runs(cfg, "catcher", 3) == passes
    with pytest.raises(ValueError, match="PipelineConfig.rgb_students: .* has 3 members"):
        rgb_teachers(dataclasses.replace(cfg, rgb_students=((4,),)))
    # member 0 is the merged pair itself
    assert rgb_teachers(dataclasses.replace(cfg, rgb_students=((0,), (1, 0)))) == [
        (tmp_path / "catcher", ()),
        (base, (tmp_path / "catcher",)),
    ]
    with pytest.raises(ValueError, match="PipelineConfig.rgb_students must be one or more"):
        dataclasses.replace(cfg, rgb_students=((-1, 1),))
    import torch

    ens_ckpt = torch.load(tmp_path / "ensemble" / "checkpoint.pt", weights_only=False)["agents"]["thrower"]
    actor = [k for k in ens_ckpt if k.startswith("actor.")]
    for p in (*passes, *polish):
        pass_ckpt = torch.load(p / "checkpoint.pt", weights_only=False)["agents"]["thrower"]
        assert actor and all(torch.equal(ens_ckpt[k], pass_ckpt[k]) for k in actor)
    # The RGB student of the catcher stage's pair, a pass from it distilled from the privileged
    # catcher in rgb mode at the polishing rates, on its thrower, a pass from that one on
    # `rgb_chain_objects`, and their merge.
    student, rgb_pass, chained = tmp_path / "rgb_student1", tmp_path / "rgb_polish1", tmp_path / "rgb_chain1"
    assert json.loads((student / "config.json").read_text())["distill"]["teacher"] == str(
        tmp_path / "catcher"
    )
    run = json.loads((rgb_pass / "config.json").read_text())
    assert run["distill"]["init_from"] == str(student / "checkpoint.pt")
    assert (run["distill"]["seed"], run["distill"]["lr"], run["distill"]["feature_source"]) == (
        2,
        1e-4,
        "rgb",
    )
    assert run["distill"]["student_only"] == ["thrower"] and run["env"]["feature_source"] == "rgb"
    run = json.loads((chained / "config.json").read_text())["distill"]
    assert run["init_from"] == str(rgb_pass / "checkpoint.pt")
    assert (run["seed"], run["lr"], run["objects"], run["feature_source"]) == (4, 1e-4, "cube", "rgb")
    final = json.loads((tmp_path / "rgb" / "config.json").read_text())["merge"]
    assert final["members"] == [str(p / "checkpoint.pt") for p in (student, rgb_pass, chained)]
    assert final["kept"] == ["thrower"]
    assert rgb_runs(dataclasses.replace(cfg, rgb_polish_seeds=(), rgb_chain_seeds=()), 2) == (
        [tmp_path / "rgb_student1", tmp_path / "rgb_student2"],
        tmp_path / "rgb",
        [],
        [],
    )
    assert rgb_runs(dataclasses.replace(cfg, rgb_polish_seeds=()), 1) == ([student], student, [], [chained])
    assert rgb_runs(cfg, 2)[1] == tmp_path / "rgb_students"
    # The rgb_catcher stage: a catcher from nothing beside the privileged thrower, paired with the
    # RGB pair's thrower, two rgb-mode passes from that pair on its throws, and their merge.
    prior = json.loads((tmp_path / "rgb_catcher_prior" / "config.json").read_text())
    assert prior["distill"]["agents"] == ["catcher"] and prior["distill"]["init_from"] is None
    assert prior["env"]["feature_source"] == "geometric" and prior["env"]["action_filter"] == [1.0, 0.35]
    paired = tmp_path / "rgb_catcher_pair"
    rgb_thrower = torch.load(tmp_path / "rgb" / "checkpoint.pt", weights_only=False)["agents"]["thrower"]
    paired_thrower = torch.load(paired / "checkpoint.pt", weights_only=False)["agents"]["thrower"]
    assert all(torch.equal(rgb_thrower[k], paired_thrower[k]) for k in actor)
    passes = [tmp_path / f"rgb_catcher_pass{k}" for k in (1, 2)]
    runs = [json.loads((p / "config.json").read_text()) for p in passes]
    assert [r["distill"]["init_from"] for r in runs] == [str(paired / "checkpoint.pt")] * 2
    assert [(r["distill"]["seed"], r["distill"]["lr"], r["distill"]["objects"]) for r in runs] == [
        (2, 1e-3, "cube"),
        (3, 1e-3, "cube"),
    ]
    assert all(
        r["distill"]["student_only"] == ["thrower"] and r["env"]["feature_source"] == "rgb" for r in runs
    )
    assert all(r["env"]["action_filter"] == [0.5, 0.35] for r in runs)
    # The passes read as the prior does: its tracked tau_f, with its gains.
    assert all(
        (r["env"]["averaged"], r["env"]["average_weight"], r["env"]["average_trend"])
        == (["catcher.tau_f"], 0.1, 0.05)
        for r in runs + [prior]
    )
    merged = json.loads((tmp_path / "rgb_catcher_merge" / "config.json").read_text())["merge"]
    assert merged["members"] == [str(p / "checkpoint.pt") for p in passes] and merged["kept"] == ["thrower"]
    # OUT/rgb_catcher: the merge with its catcher's arm commands x 0.9 about the first pass's labels' mean
    final = json.loads((tmp_path / "rgb_catcher" / "config.json").read_text())
    assert (
        final["merge"] == merged and final["scale"]["scale"] == 0.9 and final["scale"]["agent"] == "catcher"
    )
    arm = np.load(passes[0] / "dataset.npz")["catcher_label"][:, :7].mean(0)
    np.testing.assert_allclose(final["scale"]["mean"], arm, rtol=1e-6)
    assert rgb_pair(cfg) == "rgb_catcher" and rgb_pair(dataclasses.replace(cfg, stages=("eval",))) == "rgb"
    assert rgb_pair(dataclasses.replace(cfg, rgb_pair="rgb")) == "rgb"
    assert json.loads((tmp_path / "pi_star" / "bc_eval.json").read_text())["randomize"] is True
    # MAPPO started from the prior's actors, regularised toward this pipeline's pi*.
    run = load_run_config(tmp_path / "mappo")
    assert run.init_from == tmp_path / "prior" / "checkpoint.pt"
    assert run.algo.human_policy == tmp_path / "pi_star" / "policy.pt" and run.algo.lambda_reg == 0.2
    assert run.algo.critic_warmup == 1 and run.env.action_filter == (1.0, 0.35)
    assert run.algo.desired_kl == 0.01  # the actors' trust region
    assert run.algo.anchor_coef == 1.0  # and their anchor to the prior
    assert mappo_config(cfg, tmp_path / "mappo").env.num_envs == 4
    record = json.loads((tmp_path / "pipeline.json").read_text())
    assert set(record) == set(stages) and all(v["seconds"] > 0 for v in record.values())
    again = pipeline(cfg)
    assert all("skipped" in line for line in again.splitlines())


def test_priors_are_distilled_on_each_object_set(tmp_path):
    cfg = PipelineConfig(out=tmp_path, seed=3, prior_seeds=2)
    assert cfg.prior_objects == ("train_sized", "train") and cfg.ensemble.objects == "train_sized"
    assert prior_runs(cfg) == [
        (tmp_path / "prior", "train_sized", 3),
        (tmp_path / "prior_seed4", "train_sized", 4),
        (tmp_path / "prior_train_seed3", "train", 3),
        (tmp_path / "prior_train_seed4", "train", 4),
    ]
    with pytest.raises(ValueError, match="PipelineConfig.prior_objects"):
        PipelineConfig(out=tmp_path, prior_objects=("train", "train"))
    with pytest.raises(ValueError, match="PipelineConfig.prior_objects"):
        PipelineConfig(out=tmp_path, prior_objects=())
    with pytest.raises(ValueError, match="PipelineConfig.catcher_seeds"):
        PipelineConfig(out=tmp_path, catcher_seeds=())
    with pytest.raises(ValueError, match="PipelineConfig.catcher_polish_seeds"):
        PipelineConfig(out=tmp_path, catcher_polish_seeds=(-1,))
    with pytest.raises(ValueError, match=r"PipelineConfig.rgb_polish_seeds must be seeds >= 0, got \(-2,\)"):
        PipelineConfig(out=tmp_path, rgb_polish_seeds=(-2,))
    with pytest.raises(ValueError, match=r"PipelineConfig.rgb_chain_seeds must be seeds >= 0, got \(-1,\)"):
        PipelineConfig(out=tmp_path, rgb_chain_seeds=(-1,))
    with pytest.raises(ValueError, match=r"PipelineConfig.rgb_catcher_seeds must be one or more seeds >= 0"):
        PipelineConfig(out=tmp_path, rgb_catcher_seeds=())
    with pytest.raises(ValueError, match=r"PipelineConfig.rgb_catcher_arm_scale must be in \(0, 2\]"):
        PipelineConfig(out=tmp_path, rgb_catcher_arm_scale=0.0)
    with pytest.raises(ValueError, match="PipelineConfig.rgb_pair must be 'rgb' or 'rgb_catcher', got 'cat'"):
        PipelineConfig(out=tmp_path, rgb_pair="cat")
    with pytest.raises(ValueError, match=r"PipelineConfig.mappo_desired_kl must be >= 0, got -0.1"):
        PipelineConfig(out=tmp_path, mappo_desired_kl=-0.1)
    with pytest.raises(ValueError, match=r"PipelineConfig.mappo_anchor_coef must be >= 0, got -1"):
        PipelineConfig(out=tmp_path, mappo_anchor_coef=-1)
    with pytest.raises(ValueError, match="PipelineConfig.rgb_chain_objects: unknown object name 'cubes'"):
        PipelineConfig(out=tmp_path, rgb_chain_objects="cubes")
    with pytest.raises(ValueError, match=r"PipelineConfig.catcher_polish_lr .* got \(1e-05, 0.0001\)"):
        PipelineConfig(out=tmp_path, catcher_polish_lr=(1e-5, 1e-4))


def test_unknown_stage_is_refused(tmp_path):
    with pytest.raises(ValueError, match="PipelineConfig.stages"):
        PipelineConfig(out=tmp_path, stages=("pi_star", "fly"))
