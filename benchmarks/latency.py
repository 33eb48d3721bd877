"""Per-control-step latency of the deployment runtime on one CPU core: torch vs onnxruntime.

The shipped RGB policy is exported (`dydex export`) into a temporary folder unless `--export` names
one, and one simulated robot (`dydex deploy sim`'s env, one object) runs the closed loop for
`--steps` control steps per backend. Per step two intervals are timed with `perf_counter`:

* render: the head-camera frame of the robot's current state (`vision.camera.HeadCamera`, the
  same renderer `dydex deploy sim` uses), what a real robot's camera driver would hand over;
* step: `Runtime.step` on that frame and the joint readings: encoder, both actors, the arm
  filter, action scaling and every safety rule (the kinematic self-collision check included).

"onnxruntime" is the runtime as shipped; "torch" is the same runtime with its onnxruntime sessions
replaced by the checkpoint's torch modules (`torch.no_grad`, one thread), so the two differ only in
the inference engine. The process is pinned to one core (`os.sched_setaffinity`), torch and
onnxruntime use one thread, and the backends are measured in interleaved rounds. Physics is not
timed: on a robot it is the world.

    python benchmarks/latency.py                           # the table, JSON beside it
    python benchmarks/latency.py --steps 2000 --json docs/benchmarks_latency.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import dydex  # noqa: F401  (first: it points MuJoCo at headless EGL)

# isort: split
import numpy as np
import torch

from dydex.deploy.export import ExportConfig, export
from dydex.deploy.manifest import read_manifest
from dydex.deploy.runtime import Runtime
from dydex.deploy.sim import DeploySimConfig, normalised, sim_env

ROOT = Path(__file__).resolve().parents[1]
GOAL_MS = 5.0  # p99 without rendering
BUDGET_MS = 1000.0 / 60.0


class TorchSession:
    """A torch module behind onnxruntime's `run(None, feeds)` interface."""

    def __init__(self, module: torch.nn.Module) -> None:
        self.module = module.eval()

    def run(self, _outputs, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        (x,) = feeds.values()
        with torch.no_grad():
            return [self.module(torch.from_numpy(x)).numpy()]


def torch_runtime(base: Runtime) -> Runtime:
    """A clone of `base` whose models run in torch (the checkpoint's own modules)."""
    from dydex.envs.handover import HandoverEnv
    from dydex.eval.evaluate import load_algorithm, run_env_config
    from dydex.vision.encoder import load_encoder

    m = base.manifest
    checkpoint = Path(m.data["checkpoint"])
    env_cfg = run_env_config(checkpoint)
    env = HandoverEnv(dataclasses.replace(env_cfg, num_envs=1, objects="cube", feature_source="none"))
    algorithm, _ = load_algorithm(checkpoint, env)
    env.close()
    rt = base.clone()
    rt.policies = {
        name: (entry, TorchSession(algorithm.policy().actors[name]))
        for name, (entry, _) in base.policies.items()
    }
    if base.encoder is not None:
        rt.encoder = TorchSession(load_encoder(m.data["encoder"]["source"])[0])
    return rt


def percentiles(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def measure(export_dir: Path, steps: int, rounds: int, objects: str) -> dict:
    manifest = read_manifest(export_dir)
    cfg = DeploySimConfig(export=export_dir, objects=objects, episodes=1, envs_per_object=1, progress=False)
    env, _ = sim_env(manifest, cfg, "none")
    ort_rt = Runtime(manifest)
    runtimes = {"onnxruntime": ort_rt, "torch": torch_runtime(ort_rt)}
    source = env.feature_source
    camera = source.camera
    times = {name: {"render": [], "step": []} for name in runtimes}
    env.reset(seed=0)
    clock = 0.0
    per_round = max(1, steps // rounds)
    for _ in range(rounds):
        for name, rt in runtimes.items():
            rt.reset()
            env.reset()
            for _ in range(per_round):
                clock += rt.dt
                t0 = time.perf_counter()
                frame = camera.render(env, np.array([0]))[0][0] if camera is not None else source.frames[0]
                t1 = time.perf_counter()
                obs = env.last_obs
                q = {a: obs[a][0, env.layout.obs[a]["q"]] for a in rt.agents}
                qdot = {a: env.joint_vel(a)[0] for a in rt.agents}
                cmd = rt.step(frame, q, qdot, env.target[0], clock)
                t2 = time.perf_counter()
                times[name]["render"].append(1e3 * (t1 - t0))
                times[name]["step"].append(1e3 * (t2 - t1))
                env.step({a: normalised(rt, cmd, a)[None] for a in rt.agents})
                if env.episode_length[0] == 0:  # the episode ended: the env started the next one
                    rt.reset()
    env.close()
    out = {}
    for name, t in times.items():
        with_render = [r + s for r, s in zip(t["render"], t["step"], strict=True)]
        out[name] = {"without_rendering": percentiles(t["step"]), "with_rendering": percentiles(with_render)}
    return out


def markdown(result: dict) -> str:
    lines = [
        "| engine | rendering | p50 ms | p99 ms | max ms |",
        "|---|---|---|---|---|",
    ]
    for name in ("torch", "onnxruntime"):
        for key, label in (("without_rendering", "no"), ("with_rendering", "yes")):
            r = result["latency"][name][key]
            lines.append(f"| {name} | {label} | {r['p50']:.2f} | {r['p99']:.2f} | {r['max']:.2f} |")
    p99 = result["latency"]["onnxruntime"]["without_rendering"]["p99"]
    verdict = "met" if p99 <= GOAL_MS else "not met"
    lines += [
        "",
        f"Goal p99 <= {GOAL_MS:.0f} ms without rendering (onnxruntime): {verdict} ({p99:.2f} ms); "
        f"the 60 Hz budget is {BUDGET_MS:.1f} ms. {result['steps']} steps per engine, "
        f"{result['rounds']} interleaved rounds, one core, {result['machine']}.",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--export", type=Path, default=None, help="an export folder (default: export mappo_rgb)"
    )
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "checkpoints" / "mappo_rgb")
    parser.add_argument("--steps", type=int, default=1200, help="control steps per engine")
    parser.add_argument("--rounds", type=int, default=4, help="interleaved rounds")
    parser.add_argument("--objects", default="cube", help="the simulated robot's object")
    parser.add_argument("--core", type=int, default=0, help="the CPU core to pin to")
    parser.add_argument("--json", type=Path, default=None, help="write the result as JSON here")
    args = parser.parse_args()
    if args.steps < 1 or args.rounds < 1:
        parser.error("--steps and --rounds must be >= 1")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.core})
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.export
        if folder is None:
            folder = Path(tmp) / "export"
            export(ExportConfig(checkpoint=args.checkpoint, out=folder))
        latency = measure(folder, args.steps, args.rounds, args.objects)
        manifest = read_manifest(folder).data
    result = {
        "checkpoint": manifest["checkpoint"],
        "features": manifest["features"]["source"],
        "steps": args.steps,
        "rounds": args.rounds,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}",
        "latency": latency,
    }
    text = markdown(result)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
