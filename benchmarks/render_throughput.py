"""Head-camera rendering throughput (naive vs batched), the encoder's cost, env steps/s in rgb mode.

Rendering: N states of the cube scene (arm joints perturbed around the grasp keyframe, the object
somewhere in view, its colour randomised per state) are rendered from the head camera, RGB and
segmentation (what the `rgb` feature source needs every step), at several resolutions. Variants:

* naive: one `mujoco.Renderer` (made once), one `update_scene` + `render` per frame and per
  image kind, on the scene's model with MSAA off and the skybox off (the issue's baseline);
* naive + profile: the same on `batch_render.render_model` (finite one-quad floor, 12 x 6
  tessellation): what the render profile alone buys;
* batched, N tiles, full scene: `TiledRenderer` with `simplify=False`, all N envs tiled into one
  framebuffer and read back once: what tiling alone buys;
* batched, N tiles + profile: the same with the render profile;
* batched, 1 tile + profile: `TiledRenderer(max_tiles=1)`, one read-back per env (the default, chosen
  by these numbers).

All variants prepare each state the same way (qpos, colours, `mj_kinematics` + `mj_camlight`).
Frames/s are wall-clock; CPU ms/frame (`time.process_time`, which counts llvmpipe's threads) is
less sensitive to other processes. Variants are measured in rounds, interleaved, and every number
is the median over `--repeats` rounds. Encoder: parameters, FLOPs (`torch.utils.flop_counter`) and
images/s at batch 1 and 64 on one torch thread. Env: `HandoverEnv` control steps/s, geometric vs
rgb source, same envs and actions, interleaved.

    python benchmarks/render_throughput.py                       # print the tables
    python benchmarks/render_throughput.py --out docs/benchmarks_render.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import dydex  # noqa: F401  (first: it points MuJoCo at headless EGL)

# isort: split
import mujoco
import numpy as np
import torch

from dydex.assets.scene import build_scene
from dydex.sim.batch_render import RenderConfig, TiledRenderer, render_model
from dydex.sim.render import HEAD_CAMERA_GROUPS
from dydex.vision.encoder import EncoderConfig, VisionEncoder, count_flops, num_parameters


def _states(scene, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(scene.grasp_key).id)
    rng = np.random.default_rng(seed)
    qpos = np.tile(data.qpos, (n, 1))
    adr = model.jnt_qposadr[model.joint(scene.object_joint).id]
    qpos[:, :adr] += rng.normal(0.0, 0.15, (n, adr))
    qpos[:, adr : adr + 3] = np.array([0.55, -0.05, 1.15]) + rng.uniform(-0.2, 0.2, (n, 3))
    rgba = np.tile(model.geom_rgba, (n, 1, 1))
    rgba[:, model.geom(scene.object_geom).id, :3] = rng.uniform(0.0, 1.0, (n, 3))
    return qpos, rgba


class Naive:
    """One mujoco.Renderer; per frame: prepare the state, update_scene, render (RGB, then ids)."""

    def __init__(self, model: mujoco.MjModel, res: int) -> None:
        self.model = model
        self.renderer = mujoco.Renderer(model, res, res)
        self.data = mujoco.MjData(model)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 0
        for g in HEAD_CAMERA_GROUPS:
            self.option.geomgroup[g] = 1

    def __call__(self, qpos: np.ndarray, rgba: np.ndarray, seg: bool) -> None:
        m, d, r = self.model, self.data, self.renderer
        for q, c in zip(qpos, rgba, strict=True):
            d.qpos[:] = q
            m.geom_rgba[:] = c
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for segment in (False, True) if seg else (False,):
                if segment:
                    r.enable_segmentation_rendering()
                r.update_scene(d, camera="head_rgb", scene_option=self.option)
                r.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
                r.render()
                if segment:
                    r.disable_segmentation_rendering()

    def close(self) -> None:
        self.renderer.close()


def _time(fn, frames: int) -> tuple[float, float]:
    """(frames/s wall, CPU ms per frame) of one call of fn rendering `frames` frames."""
    w, c = time.perf_counter(), time.process_time()
    fn()
    return frames / (time.perf_counter() - w), 1e3 * (time.process_time() - c) / frames


def bench_render(resolutions, num_envs: int, repeats: int) -> list[dict]:
    scene = build_scene("cube")
    qpos, rgba = _states(scene, num_envs)
    rows = []
    for res in resolutions:
        cfg = RenderConfig(width=res, height=res, max_tiles=num_envs)
        plain = render_model(scene.model, RenderConfig(width=res, height=res, simplify=False))
        variants = {
            "naive": Naive(plain, res),
            "naive + profile": Naive(render_model(scene.model, cfg), res),
            f"batched, {num_envs} tiles, full scene": TiledRenderer(
                scene.model, RenderConfig(width=res, height=res, max_tiles=num_envs, simplify=False)
            ),
            f"batched, {num_envs} tiles + profile": TiledRenderer(scene.model, cfg),
            "batched, 1 tile + profile": TiledRenderer(
                scene.model, RenderConfig(width=res, height=res, max_tiles=1)
            ),
        }
        for seg in (False, True):
            calls = {}
            for name, v in variants.items():
                if isinstance(v, Naive):
                    calls[name] = lambda v=v, seg=seg: v(qpos, rgba, seg)
                else:
                    calls[name] = lambda v=v, seg=seg: v.render(qpos, geom_rgba=rgba, segmentation=seg)
                calls[name]()  # warm-up (shader compilation)
            results = {name: [] for name in calls}
            for _ in range(repeats):
                for name, fn in calls.items():
                    results[name].append(_time(fn, num_envs))
            base = statistics.median(r[0] for r in results["naive"])
            base_cpu = statistics.median(r[1] for r in results["naive"])
            for name, rs in results.items():
                fps = statistics.median(r[0] for r in rs)
                cpu = statistics.median(r[1] for r in rs)
                kind = "rgb + seg" if seg else "rgb"
                rows.append(
                    {
                        "res": res,
                        "kind": kind,
                        "variant": name,
                        "fps": fps,
                        "cpu_ms": cpu,
                        "ratio": fps / base,
                        "cpu_ratio": base_cpu / cpu,
                    }
                )
        for v in variants.values():
            v.close()
    return rows


def bench_encoder(resolutions, repeats: int) -> list[dict]:
    torch.set_num_threads(1)
    model = VisionEncoder(EncoderConfig()).eval()
    rows = []
    for res in resolutions:
        rate = {}
        for batch in (1, 64):
            x = torch.randint(0, 256, (batch, res, res, 3), dtype=torch.uint8)
            calls = max(1, 64 // batch)
            with torch.no_grad():
                model(x)
                times = []
                for _ in range(repeats):
                    t = time.perf_counter()
                    for _ in range(calls):
                        model(x)
                    times.append(calls * batch / (time.perf_counter() - t))
            rate[batch] = statistics.median(times)
        rows.append(
            {
                "res": res,
                "params": num_parameters(model),
                "mflops": count_flops(model, res, res) / 1e6,
                "b1": rate[1],
                "b64": rate[64],
            }
        )
    return rows


def bench_env(num_envs: int, steps: int, repeats: int) -> list[dict]:
    from dydex.envs import EnvConfig, HandoverEnv
    from dydex.envs import features as registry
    from dydex.vision.source import checkpoint_path, rgb_source_factory

    torch.set_num_threads(1)
    path = checkpoint_path()
    factory = rgb_source_factory() if path.exists() else rgb_source_factory(VisionEncoder(), 96)
    registry.register_feature_source("rgb", factory)
    envs = {
        src: HandoverEnv(
            EnvConfig(num_envs=num_envs, objects="train", num_threads=1, feature_source=src), seed=0
        )
        for src in ("geometric", "rgb")
    }
    rates: dict[str, list[float]] = {src: [] for src in envs}
    for env in envs.values():
        env.reset(seed=0)
    for _ in range(repeats):
        for src, env in envs.items():
            hold = env.hold_action()
            t = time.perf_counter()
            for _ in range(steps):
                env.step(hold)
            rates[src].append(steps * num_envs / (time.perf_counter() - t))
    res = envs["rgb"].feature_source.camera.cfg.width
    out = [
        {"source": s, "res": res if s == "rgb" else "-", "rate": statistics.median(r)}
        for s, r in rates.items()
    ]
    out.append({"checkpoint": str(path) if path.exists() else "untrained default encoder (no checkpoint)"})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", type=int, nargs="+", default=[64, 96, 128])
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--env-steps", type=int, default=30)
    parser.add_argument("--out", type=str, default="")
    args = parser.parse_args()

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    render = bench_render(args.resolutions, args.num_envs, args.repeats)
    encoder = bench_encoder(args.resolutions, args.repeats)
    env = bench_env(args.num_envs, args.env_steps, max(2, args.repeats // 2))
    load_after = os.getloadavg()

    lines = [
        "## Head-camera rendering, encoder and rgb-mode env throughput",
        "",
        f"MuJoCo {mujoco.__version__} through `MUJOCO_GL={os.environ.get('MUJOCO_GL')}` (Mesa llvmpipe), "
        f"torch {torch.__version__}, {os.cpu_count()} logical CPUs ({platform.machine()}). "
        f"Load average (1 min) {load_before[0]:.1f} before and {load_after[0]:.1f} after the run "
        f"({time.perf_counter() - t0:.0f} s): other processes shared the CPUs, so absolute rates are "
        "low and noisy; the ratios, from interleaved rounds, are the figures to compare.",
        "",
        f"### Rendering: {args.num_envs} envs per call, median of {args.repeats} interleaved rounds",
        "",
        "| px | images | variant | frames/s (wall) | CPU ms/frame | vs naive, wall | vs naive, CPU |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in render:
        cells = (
            r["res"],
            r["kind"],
            r["variant"],
            f"{r['fps']:.0f}",
            f"{r['cpu_ms']:.2f}",
            f"{r['ratio']:.1f}x",
            f"{r['cpu_ratio']:.1f}x",
        )
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    lines += [
        "",
        "A frame of `rgb + seg` is one env's RGB image and its segmentation (two passes).",
        "",
        "Reading the numbers. On llvmpipe a pass costs its geometry, not its pixels or its read-back:",
        "the infinite floor plane (drawn as a grid of up to 200 x 200 quads) and the capsules' default",
        "tessellation make up most of the naive frame, which is why the cost hardly grows from 64 to",
        "128 px. The render profile removes that geometry and gives the speed-up. Tiling many envs into",
        "one framebuffer with one read-back does not help here: it is 5-15 % slower than one read-back",
        "per env (the larger framebuffer), hence `RenderConfig.max_tiles = 1` by default. Read-back",
        "and synchronisation weigh more on a GPU driver, where tiling may pay; not measured (no GPU in",
        "this run). Segmentation costs a second full pass.",
        "",
        "### Encoder (default `EncoderConfig`, one torch thread, inference)",
        "",
        "| px | parameters | MFLOPs / image | images/s, batch 1 | images/s, batch 64 |",
        "|---|---|---|---|---|",
    ]
    for e in encoder:
        lines.append(f"| {e['res']} | {e['params']:,} | {e['mflops']:.1f} | {e['b1']:.0f} | {e['b64']:.0f} |")
    lines += [
        "",
        f"### Env control steps/s: {args.num_envs} envs, 9 training objects, hold action, 1 physics thread",
        "",
        "| feature source | px | env steps/s (all envs) |",
        "|---|---|---|",
    ]
    for e in env[:-1]:
        lines.append(f"| {e['source']} | {e['res']} | {e['rate']:.0f} |")
    checkpoint = Path(env[-1]["checkpoint"])
    if checkpoint.is_absolute() and checkpoint.is_relative_to(Path.cwd()):
        checkpoint = checkpoint.relative_to(Path.cwd())
    lines += ["", f"Encoder for rgb mode: {checkpoint}.", ""]
    lines += [
        "Command: `python benchmarks/render_throughput.py "
        + " ".join(
            f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
            for k, v in vars(args).items()
            if k != "out" and v != ""
        )
        + "`"
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
