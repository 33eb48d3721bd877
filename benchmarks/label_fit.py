"""How much of its teacher's commands a student's network explains, on distillations' labels.

Every `dydex experts distill` run keeps its aggregated dataset (`dataset.npz`: the observations its
students visited, each labelled by the privileged expert). This script runs a checkpoint's actor
(its mean action) on one or more such datasets and prints, per dataset, the mean squared error to
the labels and the share of the labels' variance it explains (R^2 = 1 - SSE / SST, summed over the
action's entries) and the gain of its commands on the labels (the least-squares slope
sum cov(pred, label) / sum var(label): 1 when the student's commands are as large as its teacher's,
under 1 when they are shrunk toward their mean, as a regression on noisy inputs is), for the arm's
velocity commands and the hand's targets apart. A dataset the
network was fit on measures the fit; another run's, what it carries to states it was not fit on.
A labels' share no network explains is what the student's observation does not determine: the
observation noise, and the teacher's memory (a plan carried from step to step).

    python benchmarks/label_fit.py --checkpoint runs/s23/u2 --datasets runs/s22/c1c runs/s23/f1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

ARM = slice(0, 7)
HAND = slice(7, None)


def fit_figures(pred: np.ndarray, label: np.ndarray) -> dict[str, float]:
    """MSE, R^2 and gain of `pred` against `label` for the arm's and the hand's entries. Shapes: (n, 13)."""
    out = {}
    for name, part in (("arm", ARM), ("hand", HAND)):
        err = ((pred[:, part] - label[:, part]) ** 2).sum(0)
        centred = label[:, part] - label[:, part].mean(0)
        var = (centred**2).sum(0)
        out[f"{name}_mse"] = float(err.sum() / err.size / len(label))
        out[f"{name}_r2"] = float(1.0 - err.sum() / max(var.sum(), 1e-12))
        cov = ((pred[:, part] - pred[:, part].mean(0)) * centred).sum()
        out[f"{name}_gain"] = float(cov / max(var.sum(), 1e-12))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--datasets", type=Path, nargs="+", required=True, help="run directories or .npz files")
    ap.add_argument("--agent", default="catcher", choices=("thrower", "catcher"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from dydex.envs.handover import HandoverEnv
    from dydex.eval.evaluate import load_agents, run_env_config
    from dydex.experts.refit import load_union

    # The observation layout does not depend on the feature source: no renderer is needed.
    env = HandoverEnv(run_env_config(args.checkpoint, num_envs=1, feature_source="geometric"))
    agents, _ = load_agents(args.checkpoint, env)
    spec, actor = agents[args.agent].spec, agents[args.agent].actor
    rows = {}
    for path in args.datasets:
        try:  # the dataset's sizes checked against the checkpoint's, as `dydex experts refit` does
            data = load_union((path,), (args.agent,), {args.agent: spec.obs_dim}, {args.agent: spec.act_dim})
        except (OSError, ValueError) as err:
            ap.error(str(err))
        obs, label = data[f"{args.agent}_obs"][0], data[f"{args.agent}_label"][0]
        with torch.no_grad():
            pred = actor(torch.as_tensor(obs)).numpy()
        rows[str(path)] = {"samples": len(obs)} | fit_figures(pred, label)
    print(
        f"| {args.checkpoint}, {args.agent} | samples | arm MSE | arm R^2 | arm gain | hand MSE | hand R^2 |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(
            f"| {name} | {r['samples']} | {r['arm_mse']:.2e} | {r['arm_r2']:.3f} | {r['arm_gain']:.3f} "
            f"| {r['hand_mse']:.2e} "
            f"| {r['hand_r2']:.3f} |"
        )
    if args.json:
        args.json.write_text(json.dumps({"checkpoint": str(args.checkpoint), "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
