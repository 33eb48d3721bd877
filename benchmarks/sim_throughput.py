"""Physics throughput of `BatchedSim` next to single-threaded `mj_step` on the same model.

Two workloads, each timed over short windows that start from the same state:

* contact: reset to keyframe "grasp" (object held in the right palm), arm velocity targets 0 (hold
  position), hand position targets from the keyframe's ctrl;
* flight: the same, with the object moved 0.5 m above the right palm and thrown up at 1 m/s, so
  that it flies without touching anything for the whole window (0.4 s, re-placed every window).

Each measurement is bracketed by raw `mj_step` loops on one MjData taken just before and after it,
so the figure of merit, batched steps/s / (raw steps/s x threads in use), compares runs under the same
machine load. Every number is the median of `--repeats` measurements.

    python benchmarks/sim_throughput.py                 # the scene's cube, full run
    python benchmarks/sim_throughput.py --quick         # short run
    python benchmarks/sim_throughput.py --model stand-in --out docs/benchmarks_sim.md
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from dydex.sim import BatchedSim

WARMUP_STEPS = 12  # per window, untimed: lets the reset transient pass
WINDOW_STEPS = 36  # per window, timed; with warm-up 0.4 s at 120 Hz, the thrown object stays aloft
FLIGHT_HEIGHT = 0.5  # m above the right palm
FLIGHT_SPEED = 1.0  # m/s upward; apex 5 cm up, back 0.38 m below the start after 0.4 s


@dataclass
class Workload:
    """A model and how to start its contact and flight windows."""

    name: str
    model: mujoco.MjModel
    key: int
    ctrl: np.ndarray  # (nu,): arm velocity targets 0, hand targets from the keyframe
    palm_site: int
    obj_qpos: int  # address of the object's free joint in qpos
    obj_dof: int  # and in qvel

    def start(self, qpos: np.ndarray, qvel: np.ndarray, flight: bool) -> None:
        """Edit reset states (n, nq) / (n, nv) in place for a flight window; contact needs nothing."""
        if not flight:
            return
        data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, data, self.key)
        mujoco.mj_kinematics(self.model, data)
        above = data.site_xpos[self.palm_site] + [0.0, 0.0, FLIGHT_HEIGHT]
        qpos[..., self.obj_qpos : self.obj_qpos + 3] = above
        qvel[..., self.obj_dof : self.obj_dof + 6] = [0.0, 0.0, FLIGHT_SPEED, 0.0, 0.0, 0.0]


def _hold_ctrl(model: mujoco.MjModel, key: int) -> np.ndarray:
    ctrl = model.key_ctrl[key].copy()
    # velocity servos (affine bias -kv * qdot, no position term) hold position at target 0
    velocity = (model.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE) & (model.actuator_biasprm[:, 1] == 0)
    ctrl[velocity & (model.actuator_biasprm[:, 2] < 0)] = 0.0
    return ctrl


def _workload(model: mujoco.MjModel, name: str, palm_site: str) -> Workload:
    key = model.key("grasp").id
    joint = model.joint("object_joint")
    return Workload(
        name=name,
        model=model,
        key=key,
        ctrl=_hold_ctrl(model, key),
        palm_site=model.site(palm_site).id,
        obj_qpos=int(joint.qposadr[0]),
        obj_dof=int(joint.dofadr[0]),
    )


def scene_workload(obj: str = "cube") -> Workload:
    from dydex.assets.scene import build_scene

    scene = build_scene(obj)
    return _workload(scene.model, f"scene ({obj})", scene.robot.agent("thrower").palm_site)


def stand_in_workload() -> Workload:
    """A two-arm chain of the scene's size (2 x (7 arm + 11 hand) hinges + a free box, nq 43)."""
    spec = mujoco.MjSpec.from_string(_stand_in_xml())
    model = spec.compile()
    data = mujoco.MjData(model)
    data.ctrl[:] = 0.0
    for _ in range(60):  # settle the box on the palm, as the scene's grasp keyframe is settled
        mujoco.mj_step(model, data)
    spec.add_key(name="grasp", qpos=data.qpos.tolist(), ctrl=data.ctrl.tolist())
    return _workload(spec.compile(), "stand-in", "right_palm_site")


def _stand_in_xml() -> str:
    arms, acts = [], []
    for side, sign in (("right", -1), ("left", 1)):
        digits = "".join(
            f'<body pos="0.10 {off} 0.012"><joint name="{side}_f{k}" axis="0 -1 0" range="0 1.6"/>'
            f'<geom type="capsule" fromto="0 0 0 0.045 0 0" size="0.0085"/>'
            f'<body pos="0.045 0 0"><joint name="{side}_f{k}_distal" axis="0 -1 0" range="0 1.7"/>'
            f'<geom type="capsule" fromto="0 0 0 0.035 0 0" size="0.008"/></body></body>'
            for k, off in enumerate((0.03, 0.01, -0.01, -0.03))
        )
        thumb = (
            f'<body pos="0.03 {-0.045 * sign} 0.012">'
            f'<joint name="{side}_thumb_yaw" axis="1 0 0" range="0 1.3"/>'
            f'<joint name="{side}_thumb_pitch" axis="0 0 1" range="0 0.6"/>'
            f'<geom type="capsule" fromto="0 0 0 0.04 {-0.02 * sign} 0" size="0.0095"/>'
            f'<body pos="0.04 {-0.02 * sign} 0">'
            f'<joint name="{side}_thumb_distal" axis="0 0 1" range="0 0.8"/>'
            f'<geom type="capsule" fromto="0 0 0 0.03 0 0" size="0.009"/></body></body>'
        )
        arm_joints = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_yaw", "wrist_pitch")
        arms.append(
            f'<body name="{side}_upper" pos="0 {0.19 * sign} 1.43" gravcomp="1">'
            f'<joint name="{side}_shoulder_pitch" axis="0 1 0"/>'
            f'<joint name="{side}_shoulder_roll" axis="1 0 0"/>'
            f'<joint name="{side}_shoulder_yaw" axis="0 0 1"/>'
            f'<geom type="capsule" fromto="0 0 0 0 0 -0.29" size="0.045" mass="2.1"/>'
            f'<body pos="0 0 -0.29" gravcomp="1"><joint name="{side}_elbow" axis="0 1 0"/>'
            f'<geom type="capsule" fromto="0 0 0 0.26 0 0" size="0.035" mass="1.2"/>'
            f'<body pos="0.26 0 0" gravcomp="1"><joint name="{side}_wrist_yaw" axis="1 0 0"/>'
            f'<joint name="{side}_wrist_pitch" axis="0 1 0"/><joint name="{side}_wrist_roll" axis="0 0 1"/>'
            f'<geom type="box" pos="0.05 0 0" size="0.048 0.043 0.012" mass="0.3"/>'
            f'<site name="{side}_palm_site" pos="0.05 0 0.012"/>{digits}{thumb}</body></body></body>'
        )
        for joint in (*arm_joints, "wrist_roll"):
            acts.append(f'<velocity joint="{side}_{joint}" kv="40" forcerange="-80 80"/>')
        hand = ["thumb_yaw", "thumb_pitch", "thumb_distal"] + [
            f"f{k}{d}" for k in range(4) for d in ("", "_distal")
        ]
        for joint in hand:
            acts.append(f'<position joint="{side}_{joint}" kp="4" kv="0.08" forcerange="-2 2"/>')
    return f"""<mujoco model="stand-in">
  <option timestep="{1 / 120}" integrator="implicitfast" cone="elliptic"/>
  <default><joint damping="0.5" armature="0.02"/><geom contype="2" conaffinity="0"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" contype="1" conaffinity="1"/>
    {"".join(arms)}
    <body name="object" pos="0.31 -0.19 1.183"><freejoint name="object_joint"/>
      <geom name="object_geom" type="box" size="0.03 0.03 0.03" mass="0.1" contype="1" conaffinity="3"/>
    </body>
  </worldbody>
  <actuator>{"".join(acts)}</actuator>
</mujoco>"""


def time_raw(work: Workload, flight: bool, total_steps: int) -> float:
    """Steps/s of a plain `mj_step` loop on one MjData, with the same windows as `time_batched`."""
    model, data = work.model, mujoco.MjData(work.model)
    elapsed, steps = 0.0, 0
    while steps < total_steps:
        mujoco.mj_resetDataKeyframe(model, data, work.key)
        work.start(data.qpos, data.qvel, flight)
        for _ in range(WARMUP_STEPS):
            data.ctrl[:] = work.ctrl
            mujoco.mj_step(model, data)
        start = time.perf_counter()
        for _ in range(WINDOW_STEPS):
            data.ctrl[:] = work.ctrl  # as a policy would, every step
            mujoco.mj_step(model, data)
        elapsed += time.perf_counter() - start
        steps += WINDOW_STEPS
    return steps / elapsed


def time_batched(sim: BatchedSim, work: Workload, flight: bool, total_steps: int) -> tuple[float, float]:
    """Physics steps/s of `sim` (all envs together) and the mean contact count per env."""
    ctrl = np.tile(work.ctrl, (sim.num_envs, 1))
    elapsed, steps, ncon = 0.0, 0, []
    while steps < total_steps:
        sim.reset(keyframe=work.key)
        work.start(sim.qpos, sim.qvel, flight)
        sim.forward()
        for _ in range(WARMUP_STEPS):
            sim.step(ctrl)
        start = time.perf_counter()
        for _ in range(WINDOW_STEPS):
            sim.step(ctrl)
        elapsed += time.perf_counter() - start
        steps += WINDOW_STEPS * sim.num_envs
        ncon.append(float(sim.ncon.mean()))
        if sim.unstable().any():
            raise RuntimeError(f"{work.name}: {int(sim.unstable().sum())} envs went unstable")
    return steps / elapsed, statistics.mean(ncon)


class RawPool:
    """`procs` forked processes that each time their own `mj_step` loop, started together.

    Their summed rate is the machine's raw limit with `procs` cores busy, which on a shared or
    thermally limited machine is less than `procs` x the single-process rate. Forked before any
    `BatchedSim` exists, so no thread pool is copied into them.
    """

    def __init__(self, work: Workload, procs: int) -> None:
        ctx = mp.get_context("fork")
        barrier = ctx.Barrier(procs)
        self._conns, self._procs = [], []
        for _ in range(procs):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_raw_worker, args=(work, child, barrier), daemon=True)
            proc.start()
            self._conns.append(parent)
            self._procs.append(proc)

    def run(self, flight: bool, total_steps: int) -> float:
        for conn in self._conns:
            conn.send((flight, total_steps))
        return sum(conn.recv() for conn in self._conns)

    def close(self) -> None:
        for conn, proc in zip(self._conns, self._procs, strict=True):
            conn.send(None)
            proc.join()


def _raw_worker(work: Workload, conn, barrier) -> None:
    while (job := conn.recv()) is not None:
        barrier.wait()
        conn.send(time_raw(work, *job))


@dataclass
class Row:
    mode: str
    num_envs: int
    threads: int
    variant: str
    rate: float
    raw: float  # one process
    limit: float  # min(threads, envs) processes together
    per_thread: float  # rate / (raw x threads in use)
    of_limit: float  # rate / limit
    ncon: float


def measure(
    work: Workload,
    pools: dict[int, RawPool],
    flight: bool,
    num_envs: int,
    threads: int,
    repeats: int,
    total_steps: int,
    persistent: bool = True,
    current_derived: bool = True,
) -> Row:
    sim = BatchedSim(work.model, num_envs, threads, persistent=persistent, current_derived=current_derived)
    in_use = min(sim.num_threads, num_envs)  # one env cannot use two threads

    def baseline() -> tuple[float, float]:
        raw = time_raw(work, flight, total_steps)
        return raw, (pools[in_use].run(flight, total_steps) if in_use > 1 else raw)

    rates, per_thread, of_limit, ncons = [], [], [], []
    raws = [baseline()]
    for _ in range(repeats):
        rate, ncon = time_batched(sim, work, flight, total_steps)
        raws.append(baseline())
        # bracketed by baselines just before and after, so a load change mid-measurement shows in both
        raw, limit = (0.5 * (a + b) for a, b in zip(raws[-2], raws[-1], strict=True))
        rates.append(rate)
        per_thread.append(rate / (raw * in_use))
        of_limit.append(rate / limit)
        ncons.append(ncon)
    variant = ("MjData per env" if persistent else "MjData per thread") + (
        ", current" if current_derived else ", lagging"
    )
    return Row(
        mode="flight" if flight else "contact",
        num_envs=num_envs,
        threads=threads,
        variant=variant,
        rate=statistics.median(rates),
        raw=statistics.median(r for r, _ in raws),
        limit=statistics.median(limit for _, limit in raws),
        per_thread=statistics.median(per_thread),
        of_limit=statistics.median(of_limit),
        ncon=statistics.median(ncons),
    )


def table(rows: list[Row], with_variant: bool) -> str:
    head = "| mode | envs | threads |" + (" variant |" if with_variant else "")
    head += (
        " batched steps/s | raw, 1 process | raw limit, T processes | batched / (raw x T) |"
        " batched / raw limit | contacts/env |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        line = f"| {r.mode} | {r.num_envs} | {r.threads} |" + (f" {r.variant} |" if with_variant else "")
        line += (
            f" {r.rate:,.0f} | {r.raw:,.0f} | {r.limit:,.0f} | {r.per_thread:.2f} | {r.of_limit:.2f} |"
            f" {r.ncon:.1f} |"
        )
        lines.append(line)
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", choices=("scene", "stand-in"), default="scene")
    parser.add_argument("--object", default="cube", help="scene object (with --model scene)")
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64, 256])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, help="measurements per row (default 7, quick 3)")
    parser.add_argument("--steps", type=int, help="physics steps per measurement (default 4096, quick 1024)")
    parser.add_argument("--quick", action="store_true", help="a short run: fewer, shorter repeats")
    parser.add_argument("--no-variants", action="store_true", help="skip the configuration comparison")
    parser.add_argument("--out", help="also write the Markdown to this file")
    args = parser.parse_args()
    args.repeats = args.repeats or (3 if args.quick else 7)
    args.steps = args.steps or (1024 if args.quick else 4096)

    work = scene_workload(args.object) if args.model == "scene" else stand_in_workload()
    model = work.model
    # T = min(threads, envs) processes give the raw limit for a row run on T threads
    pools = {
        t: RawPool(work, t) for t in sorted({min(t, n) for t in args.threads for n in args.envs}) if t > 1
    }
    rows = [
        measure(work, pools, flight, n, t, args.repeats, args.steps)
        for flight in (False, True)
        for n in args.envs
        for t in args.threads
    ]
    text = [
        "## Simulation throughput",
        "",
        f"Model: {work.name}, nq {model.nq}, nv {model.nv}, nu {model.nu}, "
        f"timestep {model.opt.timestep * 1e3:.2f} ms. MuJoCo {mujoco.__version__}, "
        f"{os.cpu_count()} logical CPUs ({platform.processor() or platform.machine()}).",
        "",
        "Physics steps per second of all envs together, `BatchedSim.step(ctrl)` called once per physics "
        "step in its default configuration (one MjData per env, derived fields current after each step). "
        "Baselines, timed just before and after each measurement on the same windows: *raw, 1 "
        "process*, a plain `mj_step` loop on one MjData; *raw limit, T processes*, the summed rate of "
        "T = min(threads, envs) such loops running at once in separate processes, i.e. what T busy cores "
        "of this machine deliver. *batched / (raw x T)* is the share of the single-core rate each thread "
        "reaches; *batched / raw limit* separates the batch's own overhead from the machine's multi-core "
        f"scaling. Medians of {args.repeats} measurements of >= {args.steps} steps, timed over windows of "
        f"{WINDOW_STEPS} steps after {WARMUP_STEPS} warm-up steps from the grasp keyframe. One env cannot "
        "use two threads, so N = 1 rows show the per-call overhead.",
        "",
        table(rows, with_variant=False),
    ]
    if not args.no_variants:
        t = max(args.threads)
        variants = [
            measure(work, pools, False, n, t, args.repeats, args.steps, persistent=p, current_derived=c)
            for n in args.envs
            if n > 1
            for p, c in ((True, True), (True, False), (False, False), (False, True))
        ]
        text += [
            "",
            f"Configurations, contact, {t} threads. *MjData per env*: `persistent=True` (default); "
            "*MjData per thread*: `persistent=False`. *current*: `current_derived=True` (default), position "
            "and velocity stages recomputed at the new state after each step; *lagging*: derived fields "
            "one substep behind, as after `mj_step`.",
            "",
            table(variants, with_variant=True),
        ]
    text += [
        "",
        "On a shared machine the capacity of T busy cores changes from minute to minute, and with it the "
        "absolute rates and *batched / (raw x T)*; *batched / raw limit*, measured around each row "
        "under the same load, is the figure to compare between rows and runs.",
        "",
        "Choosing a configuration: the default keeps every position-dependent output consistent with the "
        "state after each step at no cost while one batch holds up to a few dozen envs. A persistent batch "
        "keeps one MjData per env and, with hundreds of envs in one batch, runs slower (likely cache: the "
        "MjData no longer stay resident); there `persistent=False, current_derived=False` (outputs one "
        "substep behind, as "
        "after `mj_step`) is the fast choice. Recomputing the stages without persistence "
        "(`persistent=False, current_derived=True`) always costs about 40 %.",
    ]
    command = " ".join(["python benchmarks/sim_throughput.py", *sys.argv[1:]])
    text += ["", f"Command: `{command}`", ""]
    markdown = "\n".join(text)
    print(markdown)
    if args.out:
        with open(args.out, "w") as f:
            f.write(markdown)


if __name__ == "__main__":
    main()
