"""`dydex ablate`: each variant's overrides, the ablation table, and a tiny end-to-end run."""

from __future__ import annotations

import json

import pytest

from dydex.eval.ablate import (
    AblateConfig,
    ablate,
    ablation_csv,
    ablation_markdown,
    lambda_of,
    summarise_ablation,
    variant_config,
    variant_names,
)


def test_variant_overrides():
    cfg = AblateConfig(seeds=[3], lambdas=[0.05], budget_s=120)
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
    assert ours.run_name == "ours__s3"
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


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"profile": "gpu"}, "AblateConfig.profile must be one of"),
        ({"budget_s": -1}, "AblateConfig.budget_s must be >= 0"),
        ({"budget_s": 0, "iterations": 0}, "budget_s > 0 or iterations >= 1"),
        ({"variants": ["ours", "magic"]}, "AblateConfig.variants must be among"),
        ({"lambdas": [1.5]}, r"AblateConfig.lambdas must lie in \[0, 1\]"),
        ({"eval_episodes": 0}, "AblateConfig.eval_episodes must be >= 1"),
    ],
)
def test_bad_config_names_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        AblateConfig(**kw)


def test_table_is_the_mean_over_seeds():
    runs = {
        "ours": [
            {
                "train": {"hit_rate": 1.0, "success_rate": 0.5},
                "unseen": {"hit_rate": 0.5, "success_rate": 0.25},
            },
            {
                "train": {"hit_rate": 0.5, "success_rate": 0.0},
                "unseen": {"hit_rate": 0.5, "success_rate": 0.75},
            },
        ]
    }
    table = summarise_ablation(runs)
    assert table["ours"] == {
        "seeds": 2,
        "train_hit_rate": 0.75,
        "train_success_rate": 0.25,
        "unseen_hit_rate": 0.5,
        "unseen_success_rate": 0.5,
    }
    md = ablation_markdown(table)
    assert "| Ours | 75.0% | 25.0% | 50.0% | 50.0% | 2 |" in md
    assert ablation_csv(table).splitlines()[1] == "ours,0.75,0.25,0.5,0.5,2"


def test_tiny_ablation_end_to_end_and_rerun_reuses_it(tmp_path):
    cfg = AblateConfig(
        budget_s=0,
        iterations=1,
        variants=["ours", "no_human_reg", "open_loop"],
        lambdas=[],
        num_envs=9,
        eval_episodes=1,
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
