"""Cost of the hand-object distance sensors (`SceneConfig.touch_tolerance`) in the physics step.

The same scene is compiled twice, with the 24 distance sensors (tolerance 1 mm, the default) and
without them (tolerance 0), and stepped with raw single-thread `mj_step` from the grasp keyframe:
the object held in the thrower's palm (*contact*) or thrown up 0.5 m above it (*flight*). The two
models alternate in every repeat, so the ratio compares them under the same machine load; the
figures are medians over the repeats.

    python benchmarks/touch_cost.py                 # cube, 15 repeats of 600 steps
    python benchmarks/touch_cost.py --object bottle --repeats 9
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np

from dydex.assets.scene import SceneConfig, build_scene


def _steps_per_s(model: mujoco.MjModel, steps: int, flight: bool) -> float:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("grasp").id)
    if flight:
        adr = model.jnt_qposadr[model.joint("object_joint").id]
        dof = model.jnt_dofadr[model.joint("object_joint").id]
        data.qpos[adr + 2] += 0.5
        data.qvel[dof + 2] = 1.0
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", default="cube")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--steps", type=int, default=600)
    args = parser.parse_args()
    with_sensors = build_scene(args.object).model
    without = build_scene(args.object, SceneConfig(touch_tolerance=0.0)).model
    print(f"{args.object}: {with_sensors.nsensor} sensors with the tolerance, {without.nsensor} without")
    print("| workload | steps/s, without | steps/s, with | with / without |")
    print("|---|---|---|---|")
    for flight in (False, True):
        rates = {"with": [], "without": []}
        ratios = []
        for _ in range(args.repeats):
            a = _steps_per_s(without, args.steps, flight)
            b = _steps_per_s(with_sensors, args.steps, flight)
            rates["without"].append(a)
            rates["with"].append(b)
            ratios.append(b / a)
        name = "flight" if flight else "contact"
        a, b = statistics.median(rates["without"]), statistics.median(rates["with"])
        print(f"| {name} | {a:,.0f} | {b:,.0f} | {np.median(ratios):.3f} |")


if __name__ == "__main__":
    main()
