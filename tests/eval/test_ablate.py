"""`dydex ablate`: each variant's overrides, the ablation table, and a tiny end-to-end run."""

from __future__ import annotations

import json

import pytest

from dydex.eval.ablate import (
    START,
    AblateConfig,
    ablate,
    ablation_csv,
    ablation_markdown,
    lambda_of,
    summarise_ablation,
    variant_config,
    variant_names,
)


def test_variant_overrides_from_scratch():
    cfg = AblateConfig(seeds=[3], lambdas=[0.05], budget_s=120, init_from=None)
    # Without a start every variant is from scratch: "no_expert_init" would be "ours" again.
    assert variant_names(cfg) == [
        "ours",
        "no_multi_agent",
        "no_human_reg",
        "no_hybrid",
        "open_loop",
        "lambda_0.05",
    ]
    ours = variant_config(cfg, "ours", 3)
    assert (ours.algo.algo, ours.algo.lambda_reg, ours.algo.hybrid_advantage) == ("mappo", 0.2, True)
    assert ours.env.feature_source == "geometric" and ours.seed == 3 and ours.time_budget_s == 120
    assert ours.run_name == "ours__s3" and ours.init_from is None
    assert variant_config(cfg, "no_multi_agent", 3).algo.algo == "ppo"
    no_reg = variant_config(cfg, "no_human_reg", 3).algo
    assert no_reg.lambda_reg == 0.0 and no_reg.human_policy is None
    assert variant_config(cfg, "no_hybrid", 3).algo.hybrid_advantage is False
    assert variant_config(cfg, "open_loop", 3).env.feature_source == "none"
    assert variant_config(cfg, "lambda_0.05", 3).algo.lambda_reg == 0.05
    # Everything else is the profile's, the same for every variant.
    for name in variant_names(cfg):
        v = variant_config(cfg, name, 3)
        assert (v.algo.lr, v.algo.hidden, v.env.num_envs) == (
            ours.algo.lr,
            ours.algo.hidden,
            ours.env.num_envs,
        )
    assert [lambda_of(cfg, n) for n in variant_names(cfg)] == [0.2, None, 0.0, None, None, 0.05]


def test_variants_from_the_committed_start():
    cfg = AblateConfig(seeds=[0], lambdas=[], budget_s=60)
    assert cfg.init_from == START and variant_names(cfg)[-1] == "no_expert_init"
    start = json.loads((START.parent / "config.json").read_text())
    ours = variant_config(cfg, "ours", 0)
    assert ours.init_from == START
    assert (ours.algo.warm_start_std, ours.algo.critic_warmup, ours.algo.lr, ours.algo.desired_kl) == (
        0.01,
        20,
        1e-4,
        0.01,
    )
    assert ours.algo.hidden == tuple(start["algo"]["hidden"]) == (256, 256, 128)
    # The start's observations and arm filter, in every variant (from scratch too).
    for name in variant_names(cfg):
        v = variant_config(cfg, name, 0)
        assert v.env.action_filter == tuple(start["env"]["action_filter"]) == (0.5, 0.35)
        assert v.env.thrower_history == start["env"]["thrower_history"] == 4
    joint = variant_config(cfg, "no_multi_agent", 0)
    assert (joint.algo.algo, joint.algo.hidden, joint.init_from) == ("ppo", (512, 512, 256), START)
    scratch = variant_config(cfg, "no_expert_init", 0)
    assert scratch.init_from is None and scratch.algo.lr == 3e-4 and scratch.algo.critic_warmup == 0
    assert scratch.algo.desired_kl == 0.0
    # The anchor toward the start reaches every warm variant, never the one from scratch.
    assert ours.algo.anchor_coef == 1.0 and scratch.algo.anchor_coef == 0.0
    anchored = AblateConfig(seeds=[0], lambdas=[], budget_s=60, anchor_coef=0.5)
    assert variant_config(anchored, "no_human_reg", 0).algo.anchor_coef == 0.5
    assert variant_config(anchored, "no_expert_init", 0).algo.anchor_coef == 0.0
    free = AblateConfig(seeds=[0], lambdas=[], budget_s=60, anchor_coef=0)
    assert variant_config(free, "ours", 0).algo.anchor_coef == 0.0
    assert variant_config(cfg, "open_loop", 0).init_from == START


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"profile": "gpu"}, "AblateConfig.profile must be one of"),
        ({"budget_s": -1}, "AblateConfig.budget_s must be >= 0"),
        ({"budget_s": 0, "iterations": 0}, "budget_s > 0 or iterations >= 1"),
        ({"variants": ["ours", "magic"]}, "AblateConfig.variants must be among"),
        ({"lambdas": [1.5]}, r"AblateConfig.lambdas must lie in \[0, 1\]"),
        ({"eval_episodes": 0}, "AblateConfig.eval_episodes must be >= 1"),
        ({"eval_envs_per_object": 0}, "AblateConfig.eval_envs_per_object must be >= 1"),
        ({"init_from": "nowhere.pt"}, "AblateConfig.init_from: no such checkpoint file nowhere.pt"),
        ({"warm_std": 0}, "warm_std and warm_lr must be > 0"),
        ({"desired_kl": -0.1}, "AblateConfig.desired_kl must be >= 0"),
        ({"anchor_coef": -1}, "AblateConfig.anchor_coef must be >= 0"),
    ],
)
def test_bad_config_names_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        AblateConfig(**kw)


def test_table_is_the_mean_over_seeds():
    runs = {
        "ours": [
            {
                "train": {"hit_rate": 1.0, "success_rate": 0.5, "episodes": 100},
                "unseen": {"hit_rate": 0.5, "success_rate": 0.25, "episodes": 100},
            },
            {
                "train": {"hit_rate": 0.5, "success_rate": 0.0, "episodes": 100},
                "unseen": {"hit_rate": 0.5, "success_rate": 0.75, "episodes": 100},
            },
        ]
    }
    table = summarise_ablation(runs)
    assert table["ours"] == {
        "seeds": 2,
        "train_hit_rate": 0.75,
        "train_success_rate": 0.25,
        "train_episodes": 200,
        "unseen_hit_rate": 0.5,
        "unseen_success_rate": 0.5,
        "unseen_episodes": 200,
    }
    md = ablation_markdown(table)
    # Standard errors: sqrt(0.25 * 0.75 / 200) = 3.06 %, sqrt(0.5 * 0.5 / 200) = 3.54 %.
    assert "| Ours | 75.0% | 25.0 ± 3.1% | 50.0% | 50.0 ± 3.5% | 2 |" in md
    assert ablation_csv(table).splitlines()[1] == "ours,0.75,0.25,0.5,0.5,2,200,200"
    # At 0 (or 1) there is no standard error to quote; the count is.
    table["ours"]["unseen_success_rate"] = 0.0
    assert "| 50.0% | 0.0% (0 of 200) | 2 |" in ablation_markdown(table)
    # The budget line names the anchor toward the start where there is one.
    anchored = ablation_markdown(table, AblateConfig(seeds=[0], lambdas=[], budget_s=60, anchor_coef=0.5))
    assert "critics alone for 20 iterations, anchored to it with weight 0.5)" in anchored
    free = AblateConfig(seeds=[0], lambdas=[], budget_s=60, anchor_coef=0)
    assert "anchored" not in ablation_markdown(table, free)


def test_tiny_ablation_end_to_end_and_rerun_reuses_it(tmp_path):
    cfg = AblateConfig(
        budget_s=0,
        iterations=1,
        variants=["ours", "no_human_reg", "open_loop"],
        lambdas=[],
        num_envs=9,
        eval_episodes=1,
        init_from=None,
        out=tmp_path,
    )
    text = ablate(cfg)
    for label in ("Ours", "w.o. Human-Reg.", "Open-Loop"):
        assert f"| {label} |" in text
    saved = json.loads((tmp_path / "ablation.json").read_text())
    assert set(saved["table"]) == {"ours", "no_human_reg", "open_loop"}
    for row in saved["table"].values():
        assert 0.0 <= row["train_success_rate"] <= row["train_hit_rate"] <= 1.0
    for name in ("curves.png", "lambda_sweep.png", "ablation.md", "ablation.csv"):
        assert (tmp_path / name).stat().st_size > 0
    progress = (tmp_path / "ours__s0" / "progress.csv").read_text()
    assert len(progress.splitlines()) == 2  # header + the one iteration
    # A second call finds every run finished and evaluated: nothing is trained again.
    assert ablate(cfg) == text
    assert (tmp_path / "ours__s0" / "progress.csv").read_text() == progress


def test_tiny_ablation_from_the_start_evaluates_the_start_too(tmp_path):
    cfg = AblateConfig(
        budget_s=0,
        iterations=1,
        variants=["no_multi_agent"],
        lambdas=[],
        num_envs=9,
        eval_episodes=1,
        eval_envs_per_object=1,
        out=tmp_path,
    )
    text = ablate(cfg)
    assert "| Start (no training) |" in text and "| w.o. Multi-Agent |" in text
    assert f"from `{START}`" in text and "Budget: 1 iteration of training per run" in text
    saved = json.loads((tmp_path / "ablation.json").read_text())
    assert list(saved["table"]) == ["start", "no_multi_agent"]
    # One iteration in the critics' warm-up moves no actor: the single agent acts as the start.
    start = saved["table"]["start"]
    assert saved["table"]["no_multi_agent"]["train_success_rate"] == start["train_success_rate"]
    assert start["train_episodes"] == 9 and start["unseen_episodes"] == 9
