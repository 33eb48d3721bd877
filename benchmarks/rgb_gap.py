"""Where a geometric pair loses success in rgb mode: the encoder's f, or the mask's out-of-view rule.

In rgb mode two things differ from geometric mode: the policy reads the encoder's f of the rendered
frame instead of the geometric source's, and the "object out of view" failure reads the rendered
segmentation mask (no object pixel) instead of the projection of the object's centre. This script
runs a checkpoint in rgb mode (`dydex eval --feature-source rgb`'s env, seed and episode budgets)
with the f it acts on chosen by `--policy-f`:

* encoder: the encoder's f (what `dydex eval --feature-source rgb` measures);
* geometric: the geometric source's f of the same state, while the frame is still rendered and
  encoded, so that only the out-of-view rule differs from geometric mode.

Either way it records the encoder's error on the centre, (x_c - x_c*)^2 + (y_c - y_c*)^2 per env
and frame, split by whether the object is within `--near` m of the catcher's palm.

    python benchmarks/rgb_gap.py --policy-f geometric --episodes 48 --seed 11 --json out/gap_geo.json
    python benchmarks/rgb_gap.py --policy-f encoder --episodes 48 --seed 11 --json out/gap_rgb.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


class RecordingSource:
    """The env's rgb feature source, its f replaced by the geometric one's where asked, its centre
    error recorded (near / far from the catcher's palm)."""

    def __init__(self, rgb, policy_f: str, near: float) -> None:
        self.rgb, self.policy_f, self.near = rgb, policy_f, near
        self.errors: dict[str, list[np.ndarray]] = {"near": [], "far": []}

    @property
    def visible(self) -> np.ndarray:
        return self.rgb.visible

    def __call__(self, env, env_ids=None) -> np.ndarray:
        ids = slice(None) if env_ids is None else np.asarray(env_ids)
        f_rgb = self.rgb(env, env_ids)
        f_geo = env.geometric_features(env)[ids]
        dist = np.linalg.norm(env.object_pos - env.palm_pos("catcher"), axis=1)[ids]
        err = ((f_rgb - f_geo)[:, 1:3] ** 2).sum(axis=1)
        self.errors["near"].append(err[dist < self.near])
        self.errors["far"].append(err[dist >= self.near])
        return f_geo if self.policy_f == "geometric" else f_rgb

    def close(self) -> None:
        self.rgb.close()


def main() -> None:
    from dydex.eval.evaluate import EvalConfig, PolicyPair, checkpoint_file, make_eval_env, rollout
    from dydex.eval.metrics import summarise

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, default=Path("checkpoints/mappo_cpu_geometric"))
    ap.add_argument("--policy-f", choices=("encoder", "geometric"), default="geometric")
    ap.add_argument("--objects", default="train")
    ap.add_argument("--episodes", type=int, default=48, help="episodes per object")
    ap.add_argument("--envs-per-object", type=int, default=12)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--near", type=float, default=0.12, help="m from the catcher's palm")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.episodes < 1 or args.envs_per_object < 1 or not args.near > 0:
        ap.error("--episodes and --envs-per-object must be >= 1, --near > 0 m")

    cfg = EvalConfig(
        checkpoint=args.checkpoint,
        objects=args.objects,
        episodes=args.episodes,
        envs_per_object=args.envs_per_object,
        seed=args.seed,
        feature_source="rgb",
        human_policy=None,
    )
    env, per_env = make_eval_env(cfg)
    try:
        source = env.feature_source = RecordingSource(env.feature_source, args.policy_f, args.near)
        pair = PolicyPair(checkpoint_file(cfg.checkpoint), env)
        outcomes = rollout(env, pair, per_env, cfg.seed).outcomes
        table = summarise(outcomes, [o.name for o in env.objects])
    finally:
        env.close()
    avg = table["average"]
    result = {
        "checkpoint": str(args.checkpoint),
        "policy_f": args.policy_f,
        "objects": args.objects,
        "episodes_per_object": args.episodes,
        "seed": args.seed,
        "success_rate": avg["success_rate"],
        "failures": avg["failures"],
        "centre_sq_error": {},
    }
    for where, parts in source.errors.items():
        e = np.concatenate(parts)
        result["centre_sq_error"][where] = {
            "frames": int(e.size),
            "mean": float(e.mean()),
            "p95": float(np.quantile(e, 0.95)),
            "p99": float(np.quantile(e, 0.99)),
        }
    text = json.dumps(result, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
