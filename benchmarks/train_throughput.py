"""Training throughput: samples/s of one iteration split into simulation, inference and update.

    python benchmarks/train_throughput.py --iterations 3 --out docs/benchmarks_train.md

For each profile (`cpu`, `paper`), runs a few training iterations with the profile's network
sizes, env count and update schedule (no checkpoints), and reports medians over iterations after
the first. Also times one actor+critic forward/backward at the profiles' minibatch sizes, the
figure the `cpu` profile's sizes were chosen from.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import torch

from dydex.policies.networks import mlp
from dydex.rl.config import PROFILES
from dydex.rl.trainer import Trainer


def time_iterations(profile: str, iterations: int, num_envs: int | None) -> dict[str, float]:
    cfg = PROFILES[profile]()
    env = cfg.env if num_envs is None else dataclasses.replace(cfg.env, num_envs=num_envs)
    algo = dataclasses.replace(cfg.algo, lambda_reg=0.0)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = dataclasses.replace(
            cfg,
            env=env,
            algo=algo,
            iterations=iterations,
            log_dir=Path(tmp),
            checkpoint_every=10**9,
            torch_threads=1,
        )
        trainer = Trainer(cfg)
        rows = []
        for _ in range(iterations):
            t0 = time.perf_counter()
            stats = trainer.collect()
            t1 = time.perf_counter()
            trainer.learn()
            t2 = time.perf_counter()
            rows.append((stats["timing"]["sim"], stats["timing"]["inference"], t1 - t0, t2 - t1))
    rows = rows[1:] if len(rows) > 1 else rows
    samples = cfg.algo.rollout_steps * env.num_envs
    med = [statistics.median(r[i] for r in rows) for i in range(4)]
    total = med[2] + med[3]
    return {
        "profile": profile,
        "envs": env.num_envs,
        "samples/iter": samples,
        "sim_s": med[0],
        "inference_s": med[1],
        "update_s": med[3],
        "samples/s": samples / total,
    }


def time_mlp(hidden: tuple[int, ...], batch: int, repeats: int = 10) -> float:
    """Milliseconds for forward+backward of an actor-sized and a critic-sized MLP."""
    actor, critic = mlp(64, hidden, 13), mlp(120, hidden, 1)
    x_a, x_c = torch.randn(batch, 64), torch.randn(batch, 120)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        (actor(x_a).square().mean() + critic(x_c).square().mean()).backward()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--paper-envs", type=int, default=None, help="override the paper profile's env count")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)

    lines = [
        "| profile | envs | samples/iter | sim s | inference s | update s | samples/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for profile in ("cpu", "paper"):
        r = time_iterations(profile, args.iterations, args.paper_envs if profile == "paper" else None)
        cells = [r["profile"], r["envs"], r["samples/iter"], f"{r['sim_s']:.2f}", f"{r['inference_s']:.2f}"]
        cells += [f"{r['update_s']:.2f}", f"{r['samples/s']:.0f}"]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        print(lines[-1], flush=True)
    lines += ["", "| network (hidden) | batch | actor+critic fwd+bwd ms |", "|---|---|---|"]
    for hidden, batch in (
        ((512, 512, 512), 4096),
        ((512, 512, 512), 1024),
        ((256, 256, 128), 1024),
        ((256, 256, 128), 4096),
    ):
        lines.append(f"| {hidden} | {batch} | {time_mlp(hidden, batch):.1f} |")
        print(lines[-1], flush=True)
    table = "\n".join(lines)
    print(table)
    if args.out:
        args.out.write_text(
            "# Training throughput\n\nCommand: `python benchmarks/train_throughput.py "
            f"--iterations {args.iterations}`; 1 torch thread; medians over iterations after the first.\n\n"
            + table
            + "\n"
        )


if __name__ == "__main__":
    main()
