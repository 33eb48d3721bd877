"""`dydex ablate`: the paper's ablation study and lambda_reg sweep (§IV), same seeds and budget.

    dydex ablate --budget-s 600 --seeds 0            # this machine: 10 min per variant and seed
    dydex ablate --profile paper --budget-s 0 --iterations 10000 --seeds 0 1 2   # a GPU, the paper's

Variants (each a set of overrides of the profile's TrainConfig):

    ours            MAPPO, human regularisation (lambda_reg 0.2, pi* from --human-policy),
                    hybrid advantage, visual features f
    no_multi_agent  one PPO agent on both arms (26-dim action, joint observation)
    no_human_reg    lambda_reg = 0
    no_hybrid       plain GAE advantages
    open_loop       no visual features (f = 0: the "none" feature source)
    lambda_X        the sweep: ours with lambda_reg = X (X in --lambdas; 0.2 is `ours`, 0 `no_human_reg`)

Each run trains for `--budget-s` seconds of wall-clock (or `--iterations`, whichever comes first)
into `OUT/VARIANT__sSEED`, then is evaluated with `dydex eval` on the training and the unseen
objects (`--eval-episodes` per object). Runs are resumable: a run directory that holds a
checkpoint continues (a finished one is only re-evaluated when its eval file is missing). Written:
`OUT/ablation.md|csv|json` (the paper's table layout, mean over seeds), `OUT/curves.png` (success
and hit rate vs samples per variant) and `OUT/lambda_sweep.png` (success vs lambda_reg).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dydex.eval.plots import variant_lambda
from dydex.serialize import to_jsonable

VARIANTS = ("ours", "no_multi_agent", "no_human_reg", "no_hybrid", "open_loop")
LABELS = {
    "ours": "Ours",
    "no_multi_agent": "w.o. Multi-Agent",
    "no_human_reg": "w.o. Human-Reg.",
    "no_hybrid": "w.o. Hybrid Adv.",
    "open_loop": "Open-Loop",
}


@dataclass
class AblateConfig:
    """Train and evaluate the ablation variants and the lambda_reg sweep with one budget."""

    budget_s: float = 600.0
    """Wall-clock seconds of training per variant and seed (0: train for --iterations)."""
    iterations: int = 100000
    """Iteration cap per run (the profile's rollout size sets the samples per iteration)."""
    profile: str = "cpu"
    """Training profile the variants override ("cpu" or "paper")."""
    seeds: list[int] = field(default_factory=lambda: [0])
    """Seeds; every variant runs every seed."""
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    """Which of the ablation variants to run."""
    lambdas: list[float] = field(default_factory=lambda: [0.05, 0.5])
    """Extra lambda_reg values of the sweep (0 and 0.2 come from no_human_reg and ours)."""
    human_policy: Path = Path("checkpoints/human/policy.pt")
    """pi* for the human-regularised variants."""
    eval_episodes: int = 100
    """Evaluation episodes per object (training and unseen objects)."""
    num_envs: int = 0
    """Training envs per run (0: the profile's)."""
    out: Path = Path("runs/ablate")
    """Directory of the runs and the tables."""

    def __post_init__(self) -> None:
        from dydex.rl.config import PROFILES

        if self.profile not in PROFILES:
            raise ValueError(f"AblateConfig.profile must be one of {sorted(PROFILES)}, got {self.profile!r}")
        if self.budget_s < 0:
            raise ValueError(f"AblateConfig.budget_s must be >= 0, got {self.budget_s}")
        if any(seed < 0 for seed in self.seeds):
            raise ValueError(f"AblateConfig.seeds must be >= 0, got {self.seeds}")
        if self.budget_s == 0 and self.iterations < 1:
            raise ValueError("AblateConfig: give a budget_s > 0 or iterations >= 1")
        unknown = set(self.variants) - set(VARIANTS)
        if unknown:
            raise ValueError(f"AblateConfig.variants must be among {VARIANTS}, got {sorted(unknown)}")
        for lam in self.lambdas:
            if not 0.0 <= lam <= 1.0:
                raise ValueError(f"AblateConfig.lambdas must lie in [0, 1], got {lam}")
        if self.eval_episodes < 1:
            raise ValueError(f"AblateConfig.eval_episodes must be >= 1, got {self.eval_episodes}")
        if self.num_envs < 0:
            raise ValueError(f"AblateConfig.num_envs must be >= 0, got {self.num_envs}")


def variant_names(cfg: AblateConfig) -> list[str]:
    """The runs of one seed: the chosen variants, then the extra lambda values of the sweep."""
    return list(cfg.variants) + [f"lambda_{lam:g}" for lam in cfg.lambdas]


def variant_config(cfg: AblateConfig, name: str, seed: int):
    """The TrainConfig of one variant and seed."""
    from dydex.rl.config import PROFILES

    base = PROFILES[cfg.profile]()
    algo = dataclasses.replace(
        base.algo, lambda_reg=0.2, human_policy=cfg.human_policy, hybrid_advantage=True
    )
    env = base.env if cfg.num_envs == 0 else dataclasses.replace(base.env, num_envs=cfg.num_envs)
    if name == "no_multi_agent":
        algo = dataclasses.replace(algo, algo="ppo")
    elif name == "no_human_reg":
        algo = dataclasses.replace(algo, lambda_reg=0.0, human_policy=None)
    elif name == "no_hybrid":
        algo = dataclasses.replace(algo, hybrid_advantage=False)
    elif name == "open_loop":
        env = dataclasses.replace(env, feature_source="none")
    elif name.startswith("lambda_"):
        lam = float(name.removeprefix("lambda_"))
        algo = dataclasses.replace(algo, lambda_reg=lam, human_policy=cfg.human_policy if lam > 0 else None)
    elif name != "ours":
        raise ValueError(f"unknown ablation variant {name!r}")
    return dataclasses.replace(
        base,
        env=env,
        algo=algo,
        seed=seed,
        iterations=cfg.iterations,
        time_budget_s=cfg.budget_s,
        log_dir=Path(cfg.out),
        run_name=f"{name}__s{seed}",
        profile=f"{cfg.profile}-{name}",
    )


def lambda_of(cfg: AblateConfig, name: str) -> float | None:
    """lambda_reg of a run of the sweep, None for runs outside it (`plots.variant_lambda`)."""
    return variant_lambda(name)


def _train_one(train_cfg) -> Path:
    from dydex.rl.trainer import train

    run_dir = Path(train_cfg.log_dir) / train_cfg.run_name
    if (run_dir / "checkpoint.pt").exists():  # continue a killed run
        train_cfg = dataclasses.replace(train_cfg, resume=run_dir)
    return train(train_cfg)


def _finished(run_dir: Path, cfg: AblateConfig) -> bool:
    """Whether a run spent its budget (its last logged wall-clock or iteration reached the limit)."""
    path = run_dir / "progress.csv"
    if not path.exists():
        return False
    rows = list(csv.DictReader(path.open()))
    if not rows:
        return False
    last = rows[-1]
    if cfg.budget_s and float(last["charts/wall_clock_s"]) >= cfg.budget_s:
        return True
    return int(float(last["iteration"])) >= cfg.iterations


def ablate(cfg: AblateConfig) -> str:
    """Train and evaluate every variant and seed; write the tables and figures; return the table."""
    from dydex.eval.evaluate import EvalConfig, evaluate

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict]] = {}
    for name in variant_names(cfg):
        for seed in cfg.seeds:
            train_cfg = variant_config(cfg, name, seed)
            run_dir = out / train_cfg.run_name
            if not _finished(run_dir, cfg):
                _train_one(train_cfg)
            scores = {}
            for objects in ("train", "unseen"):
                path = run_dir / f"eval_{objects}" / "eval.json"
                if not path.exists():
                    evaluate(
                        EvalConfig(
                            checkpoint=run_dir,
                            objects=objects,
                            episodes=cfg.eval_episodes,
                            seed=seed,
                            human_policy=None,
                            out=path.parent,
                        )
                    )
                scores[objects] = json.loads(path.read_text())["table"]["average"]
            results.setdefault(name, []).append(scores)
    table = summarise_ablation(results)
    (out / "ablation.json").write_text(json.dumps({"config": to_jsonable(cfg), "table": table}, indent=2))
    (out / "ablation.csv").write_text(ablation_csv(table))
    text = ablation_markdown(table, cfg)
    (out / "ablation.md").write_text(text + "\n")
    from dydex.eval.plots import plot_lambda_sweep, plot_learning_curves

    runs = [out / f"{name}__s{cfg.seeds[0]}" for name in variant_names(cfg)]
    plot_learning_curves(runs, out / "curves.png", labels=variant_names(cfg))  # success and hit rate
    sweep = {lambda_of(cfg, n): table[n] for n in table if lambda_of(cfg, n) is not None}
    if len(sweep) >= 2:
        plot_lambda_sweep(sweep, out / "lambda_sweep.png")
    return text


def summarise_ablation(results: dict[str, list[dict]]) -> dict[str, dict[str, float]]:
    """Mean over seeds of the average hit and success rates, training and unseen objects."""
    table = {}
    for name, runs in results.items():
        row = {"seeds": len(runs)}
        for objects in ("train", "unseen"):
            for metric in ("hit_rate", "success_rate"):
                row[f"{objects}_{metric}"] = float(np.mean([r[objects][metric] for r in runs]))
        table[name] = row
    return table


def ablation_markdown(table: dict[str, dict[str, float]], cfg: AblateConfig | None = None) -> str:
    """The paper's Table "Ablation study" layout."""
    lines = [
        "| | train hit | train success | unseen hit | unseen success | seeds |",
        "|---|---|---|---|---|---|",
    ]
    for name, row in table.items():
        label = LABELS.get(name, f"lambda_reg = {name.removeprefix('lambda_')}")
        cells = [f"{100 * row[k]:.1f}%" for k in ("train_hit_rate", "train_success_rate")]
        cells += [f"{100 * row[k]:.1f}%" for k in ("unseen_hit_rate", "unseen_success_rate")]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {row['seeds']} |")
    if cfg is not None:
        lines += [
            "",
            f"Budget: {cfg.budget_s:g} s of training per run (iteration cap {cfg.iterations}), profile "
            f"`{cfg.profile}`, seeds {cfg.seeds}; evaluation {cfg.eval_episodes} episodes per object, "
            "domain randomisation on.",
        ]
    return "\n".join(lines)


def ablation_csv(table: dict[str, dict[str, float]]) -> str:
    keys = ["train_hit_rate", "train_success_rate", "unseen_hit_rate", "unseen_success_rate", "seeds"]
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["variant", *keys])
    for name, row in table.items():
        writer.writerow([name] + [row[k] for k in keys])
    return buf.getvalue()
