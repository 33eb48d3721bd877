"""`dydex ablate`: the paper's ablation study and lambda_reg sweep (§IV), same seeds and budget.

    dydex ablate                                     # this machine: 250 iterations per variant and seed
    dydex ablate --profile paper --iterations 10000 --seeds 0 1 2 --eval-episodes 1000   # a GPU
    dydex ablate --init-from None                    # every variant from scratch

Every variant starts from one pair (`--init-from`, by default `checkpoints/ablation_start`: the
paper's Algorithm 1 from a good start), with its observations and arm filter, a low sigma and
critics that learn alone first; `start` is that pair evaluated as the runs are. Variants (each a
set of overrides of the profile's TrainConfig):

    ours            MAPPO, human regularisation (lambda_reg 0.2, pi* from --human-policy),
                    hybrid advantage, visual features f
    no_multi_agent  one PPO agent on both arms (26-dim action, joint observation), from the pair's
                    actors side by side (`policies.networks.block_diagonal`: it acts as the pair)
    no_human_reg    lambda_reg = 0
    no_hybrid       plain GAE advantages
    open_loop       no visual features (f = 0: the "none" feature source)
    no_expert_init  ours from scratch (the profile's initialisation and learning rate)
    lambda_X        the sweep: ours with lambda_reg = X (X in --lambdas; 0.2 is `ours`, 0 `no_human_reg`)

Each run trains for `--budget-s` seconds of wall-clock (or `--iterations`, whichever comes first)
into `OUT/VARIANT__sSEED`, then is evaluated with `dydex eval` on the training and the unseen
objects (`--eval-episodes` per object, its policy's mean action). Runs are resumable: a run
directory that holds a checkpoint continues (a finished one is only re-evaluated when its eval
file is missing). Written: `OUT/ablation.md|csv|json` (the paper's table layout, mean over seeds,
each success rate with its binomial standard error), `OUT/curves.png` (success and hit rate vs
samples per variant) and `OUT/lambda_sweep.png` (success vs lambda_reg).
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

VARIANTS = ("ours", "no_multi_agent", "no_human_reg", "no_hybrid", "open_loop", "no_expert_init")
LABELS = {
    "start": "Start (no training)",
    "ours": "Ours",
    "no_multi_agent": "w.o. Multi-Agent",
    "no_human_reg": "w.o. Human-Reg.",
    "no_hybrid": "w.o. Hybrid Adv.",
    "open_loop": "Open-Loop",
    "no_expert_init": "w.o. Expert Init",
}
START = Path("checkpoints/ablation_start/checkpoint.pt")
"""The pair every variant starts from: the first catcher pass of `dydex pipeline` run from nothing
(OUT/catcher_pass1: the ensemble's pair, its catcher distilled again from the privileged catcher
on its own thrower's throws), 256 wide, so that an update costs what the profile's does."""


@dataclass
class AblateConfig:
    """Train and evaluate the ablation variants and the lambda_reg sweep with one budget."""

    budget_s: float = 0.0
    """Wall-clock seconds of training per variant and seed (0: train for --iterations alone, the
    same samples for every variant whatever else the machine runs)."""
    iterations: int = 250
    """Iteration cap per run (the profile's rollout size sets the samples per iteration: 250 x
    2,048 = 0.5 M in the cpu profile)."""
    profile: str = "cpu"
    """Training profile the variants override ("cpu" or "paper")."""
    seeds: list[int] = field(default_factory=lambda: [0])
    """Seeds; every variant runs every seed."""
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    """Which of the ablation variants to run ("no_expert_init" only runs with `init_from`: without
    one every variant starts from scratch, and it would be "ours" again)."""
    init_from: Path | None = START
    """The checkpoint every variant but "no_expert_init" starts from (its run directory's config.json
    gives the observations and the arm filter, `rl.config.warm_env`; "no_multi_agent" starts from
    its actors side by side, `policies.networks.block_diagonal`); None: every variant from scratch,
    the profile's settings (the paper's ablation)."""
    warm_std: float = 0.01
    """With `init_from`: the actors' sigma at the start (`MAPPOConfig.warm_start_std`; the pipeline's
    MAPPO stage's)."""
    critic_warmup: int = 20
    """With `init_from`: iterations in which only the critics learn."""
    warm_lr: float = 1e-4
    """With `init_from`: the learning rate (the paper's; the profile's is for a start from scratch)."""
    desired_kl: float = 0.01
    """With `init_from`: the actors' trust region (`MAPPOConfig.desired_kl`; 0: a fixed rate, with
    which every variant lost the start's throws at its first actor update, docs/results.md)."""
    anchor_coef: float = 1.0
    """With `init_from`: the weight of KL(start || pi) on every actor that starts from the pair
    (`MAPPOConfig.anchor_coef`: Eq. 13's term toward the start instead of pi*; 0: off, with which
    every variant lost 8-96 points of the start in 250 iterations; with 1 the paper's method kept
    it over two training seeds, docs/results.md)."""
    lambdas: list[float] = field(default_factory=lambda: [0.05, 0.5])
    """Extra lambda_reg values of the sweep (0 and 0.2 come from no_human_reg and ours)."""
    human_policy: Path = Path("checkpoints/human/policy.pt")
    """pi* for the human-regularised variants."""
    eval_episodes: int = 48
    """Evaluation episodes per object (training and unseen objects)."""
    eval_envs_per_object: int = 16
    """Parallel envs per object in the evaluation (`EvalConfig.envs_per_object`)."""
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
        if self.init_from is not None:
            if not Path(self.init_from).is_file():
                raise ValueError(f"AblateConfig.init_from: no such checkpoint file {self.init_from}")
            if not (Path(self.init_from).parent / "config.json").is_file():
                raise ValueError(f"AblateConfig.init_from: no config.json beside {self.init_from}")
        if not self.warm_std > 0 or not self.warm_lr > 0:
            raise ValueError(
                f"AblateConfig: warm_std and warm_lr must be > 0, got {self.warm_std}, {self.warm_lr}"
            )
        for name in ("critic_warmup", "desired_kl", "anchor_coef"):
            if getattr(self, name) < 0:
                raise ValueError(f"AblateConfig.{name} must be >= 0, got {getattr(self, name)}")
        for lam in self.lambdas:
            if not 0.0 <= lam <= 1.0:
                raise ValueError(f"AblateConfig.lambdas must lie in [0, 1], got {lam}")
        if self.eval_episodes < 1:
            raise ValueError(f"AblateConfig.eval_episodes must be >= 1, got {self.eval_episodes}")
        if self.eval_envs_per_object < 1:
            raise ValueError(
                f"AblateConfig.eval_envs_per_object must be >= 1, got {self.eval_envs_per_object}"
            )
        if self.num_envs < 0:
            raise ValueError(f"AblateConfig.num_envs must be >= 0, got {self.num_envs}")


def variant_names(cfg: AblateConfig) -> list[str]:
    """The runs of one seed: the chosen variants, then the extra lambda values of the sweep."""
    variants = [v for v in cfg.variants if cfg.init_from is not None or v != "no_expert_init"]
    return variants + [f"lambda_{lam:g}" for lam in cfg.lambdas]


def variant_config(cfg: AblateConfig, name: str, seed: int):
    """The TrainConfig of one variant and seed."""
    from dydex.rl.config import PROFILES, warm_env

    base = PROFILES[cfg.profile]()
    algo = dataclasses.replace(
        base.algo, lambda_reg=0.2, human_policy=cfg.human_policy, hybrid_advantage=True
    )
    env = base.env if cfg.num_envs == 0 else dataclasses.replace(base.env, num_envs=cfg.num_envs)
    init = None
    if cfg.init_from is not None:
        start = Path(cfg.init_from).parent
        env = warm_env(env, start)  # the same task for every variant, the start's observations
        if name != "no_expert_init":
            init = Path(cfg.init_from)
            own = json.loads((start / "config.json").read_text())["algo"]
            algo = dataclasses.replace(
                algo,
                hidden=tuple(own["hidden"]),
                agent_hidden=dict(own.get("agent_hidden", {})),
                warm_start_std=cfg.warm_std,
                critic_warmup=cfg.critic_warmup,
                lr=cfg.warm_lr,
                desired_kl=cfg.desired_kl,
                anchor_coef=cfg.anchor_coef,
            )
    if name == "no_multi_agent":
        # One actor on both arms; from a pair, its actors side by side (their widths added).
        widths = [algo.hidden_of(a) for a in ("thrower", "catcher")] if init else [algo.hidden]
        algo = dataclasses.replace(
            algo, algo="ppo", hidden=tuple(int(sum(w)) for w in zip(*widths, strict=True)), agent_hidden={}
        )
    elif name == "no_human_reg":
        algo = dataclasses.replace(algo, lambda_reg=0.0, human_policy=None)
    elif name == "no_hybrid":
        algo = dataclasses.replace(algo, hybrid_advantage=False)
    elif name == "open_loop":
        env = dataclasses.replace(env, feature_source="none")
    elif name.startswith("lambda_"):
        lam = float(name.removeprefix("lambda_"))
        algo = dataclasses.replace(algo, lambda_reg=lam, human_policy=cfg.human_policy if lam > 0 else None)
    elif name not in ("ours", "no_expert_init"):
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
        init_from=init,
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

    def scores(checkpoint: Path, run_dir: Path, seed: int) -> dict:
        rates = {}
        for objects in ("train", "unseen"):
            path = run_dir / f"eval_{objects}" / "eval.json"
            if not path.exists():
                evaluate(
                    EvalConfig(
                        checkpoint=checkpoint,
                        objects=objects,
                        episodes=cfg.eval_episodes,
                        envs_per_object=cfg.eval_envs_per_object,
                        seed=seed,
                        human_policy=None,
                        out=path.parent,
                    )
                )
            rates[objects] = json.loads(path.read_text())["table"]["average"]
        return rates

    for seed in cfg.seeds if cfg.init_from is not None else ():
        # The start itself, evaluated as the variants are (its evaluation lives under OUT/start__sSEED).
        results.setdefault("start", []).append(
            scores(Path(cfg.init_from).parent, out / f"start__s{seed}", seed)
        )
    for name in variant_names(cfg):
        for seed in cfg.seeds:
            train_cfg = variant_config(cfg, name, seed)
            run_dir = out / train_cfg.run_name
            if not _finished(run_dir, cfg):
                _train_one(train_cfg)
            results.setdefault(name, []).append(scores(run_dir, run_dir, seed))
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
            row[f"{objects}_episodes"] = int(sum(r[objects].get("episodes", 0) for r in runs))
        table[name] = row
    return table


def ablation_markdown(table: dict[str, dict[str, float]], cfg: AblateConfig | None = None) -> str:
    """The paper's Table "Ablation study" layout; each success rate with its binomial standard error
    sqrt(p (1 - p) / n) over the n episodes behind it."""
    lines = [
        "| | train hit | train success | unseen hit | unseen success | seeds |",
        "|---|---|---|---|---|---|",
    ]
    for name, row in table.items():
        label = LABELS.get(name, f"lambda_reg = {name.removeprefix('lambda_')}")
        cells = []
        for objects in ("train", "unseen"):
            p, n = row[f"{objects}_success_rate"], row.get(f"{objects}_episodes", 0)
            if n and 0.0 < p < 1.0:
                rate = f"{100 * p:.1f} ± {100 * np.sqrt(p * (1 - p) / n):.1f}%"
            else:  # no error to quote at 0 or 1: the count says how sure
                rate = f"{100 * p:.1f}%" + (f" ({round(p * n)} of {n})" if n else "")
            cells += [f"{100 * row[f'{objects}_hit_rate']:.1f}%", rate]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {row['seeds']} |")
    if cfg is not None:
        anchor = f", anchored to it with weight {cfg.anchor_coef:g}" if cfg.anchor_coef else ""
        start = (
            f"every variant but w.o. Expert Init from `{cfg.init_from}` (sigma {cfg.warm_std:g}, lr "
            f"{cfg.warm_lr:g}, desired KL {cfg.desired_kl:g}, critics alone for {cfg.critic_warmup} "
            f"iterations{anchor})"
            if cfg.init_from is not None
            else "every variant from scratch"
        )
        budget = f"{cfg.budget_s:g} s of training per run (iteration cap {cfg.iterations})"
        if cfg.budget_s == 0:
            budget = f"{cfg.iterations} iteration{'s' * (cfg.iterations != 1)} of training per run"
        lines += [
            "",
            f"Budget: {budget}, profile "
            f"`{cfg.profile}`, seeds {cfg.seeds}, {start}; evaluation {cfg.eval_episodes} episodes per "
            "object, domain randomisation on; ± is the evaluation's binomial standard error (the spread "
            "over training seeds is not in it: more seeds measure that).",
        ]
    return "\n".join(lines)


def ablation_csv(table: dict[str, dict[str, float]]) -> str:
    keys = ["train_hit_rate", "train_success_rate", "unseen_hit_rate", "unseen_success_rate", "seeds"]
    keys += [k for k in ("train_episodes", "unseen_episodes") if all(k in row for row in table.values())]
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["variant", *keys])
    for name, row in table.items():
        writer.writerow([name] + [row[k] for k in keys])
    return buf.getvalue()
