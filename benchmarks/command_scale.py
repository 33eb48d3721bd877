"""What a student's shrunk arm commands cost in closed loop: the same network, its arm commands
scaled about their labels' mean.

A student fit by MSE on observations that do not determine its teacher's commands shrinks them
toward their mean (`benchmarks/label_fit.py` reports the gain, the least-squares slope of the
student's commands on the labels: under 1). This script writes a copy of a checkpoint whose
`--agent`'s arm entries (the first 7 of its action) are out' = m + s (out - m), with m the arm
labels' mean over a distillation's dataset (`dataset.npz`) and s `--scale`: the actor's last
layer rewritten (W' = s W, b' = s b + (1 - s) m for those rows), the hand's entries and every
other weight kept. `dydex eval` reads the copy as any run directory; nothing is retrained.

    python benchmarks/command_scale.py --checkpoint runs/s24/mB --dataset runs/s24/cB2 --scale 1.1 \
        --out runs/s25/G110
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

ARM = 7


def last_layer(state: dict, prefix: str = "actor.net.") -> str:
    """The name (without `.weight`) of the actor's output layer in an agent's state dict."""
    layers = [k[: -len(".weight")] for k in state if k.startswith(prefix) and k.endswith(".weight")]
    return max(layers, key=lambda k: int(k[len(prefix) :]))


def scale_arm(state: dict, scale: float, mean: torch.Tensor) -> dict:
    """A copy of an agent's state dict whose arm outputs are `mean + scale (out - mean)`."""
    state = {k: v.clone() for k, v in state.items()}
    name = last_layer(state)
    w, b = state[f"{name}.weight"], state[f"{name}.bias"]
    w[:ARM] *= scale
    b[:ARM] = scale * b[:ARM] + (1.0 - scale) * mean.to(b.dtype)
    return state


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="a run directory")
    ap.add_argument("--dataset", type=Path, required=True, help="a distillation's run directory or .npz")
    ap.add_argument("--scale", type=float, required=True)
    ap.add_argument("--agent", default="catcher", choices=("thrower", "catcher"))
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if not args.scale > 0:
        ap.error(f"--scale must be > 0, got {args.scale}")
    npz = args.dataset / "dataset.npz" if args.dataset.is_dir() else args.dataset
    if not npz.is_file():
        ap.error(f"--dataset: no dataset.npz at {args.dataset}")
    if not (args.checkpoint / "checkpoint.pt").is_file():
        ap.error(f"--checkpoint: no checkpoint.pt in {args.checkpoint}")

    from dydex.checkpoints import load

    mean = torch.as_tensor(np.load(npz)[f"{args.agent}_label"][:, :ARM].mean(0))
    blob = load(args.checkpoint / "checkpoint.pt", "--checkpoint")
    blob["agents"][args.agent] = scale_arm(blob["agents"][args.agent], args.scale, mean)
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(blob, args.out / "checkpoint.pt")
    config = json.loads((args.checkpoint / "config.json").read_text())
    config["command_scale"] = {"agent": args.agent, "scale": args.scale, "dataset": str(npz)}
    (args.out / "config.json").write_text(json.dumps(config, indent=2))
    print(f"wrote {args.out}: {args.agent}'s arm commands x {args.scale} about {mean.numpy().round(4)}")


if __name__ == "__main__":
    main()
