"""`dydex deploy sim`: the MuJoCo scene as the robot, driven only through the deployment runtime.

    dydex deploy sim --export out/export/mappo_rgb --objects train --episodes 20
    dydex deploy sim --export out/export/mappo_rgb --faults none drop_frames nan_joint --eval

The simulator is the export's own env (`manifest["sim_env"]`: the run's target box, randomisation,
episode length) with the evaluation's objects, seed and episode budgets (`dydex eval`'s
`episode_budgets`), so both draw the same targets, objects and randomisation. What each robot's
runtime receives is what a real robot has: the head-camera frame rendered after each control step
(RGB exports; a geometric export is given the 8-vector an object tracker would give), the joint
readings with the simulated encoders' noise and bias (the env's observation noise on q), the
joint velocities and p_target. Its commands (rad/s, rad) go back as normalised actions; the env's
own arm filter is off, the runtime filters. Success, hit and failures are counted as `dydex eval`
counts them, and the per-object table is the same.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dydex.deploy.faults import FAULTS, FaultConfig, FaultInjector, Packet, check_faults
from dydex.deploy.manifest import Manifest, read_manifest
from dydex.deploy.runtime import Commands, Runtime
from dydex.deploy.safety import RULES, SafetyConfig

SOURCE = "dydex.deploy.sim:make_sensor_source"
"""The feature source of the simulated robot: it renders (or tracks) and keeps the frames; the
env's observation features stay zero (the runtime computes its own)."""


class SensorFrames:
    """The env's feature source in `deploy sim`: the latest frame of every env, f = 0 for the env.

    RGB: the head camera of `vision.camera.HeadCamera` (the env's background noise included, drawn
    from the env's generator as the `rgb` source draws it), and `visible` from the object mask, so
    the out-of-view failure is judged as in an RGB evaluation. Otherwise: the geometric f.
    """

    name = "deploy_sensors"

    def __init__(self, env: Any) -> None:
        self.env = env
        self.size: tuple[int, int] | None = None
        """(width, height) of RGB frames; None: tracker mode (geometric f)."""
        self.frames: np.ndarray | None = None
        self.camera = None

    def configure(self, size: tuple[int, int] | None) -> None:
        """RGB frames of `size` (width, height), or tracked f with None; before the first reset."""
        self.size = size
        if size is not None:
            from dydex.sim.batch_render import RenderConfig
            from dydex.vision.camera import HeadCamera

            w, h = size
            self.camera = HeadCamera(
                self.env, RenderConfig(width=w, height=h, camera=self.env.scene.robot.camera)
            )
            self.visible = np.zeros(self.env.num_envs, dtype=bool)

    def __call__(self, env: Any, env_ids: np.ndarray | None = None) -> np.ndarray:
        ids = np.arange(env.num_envs) if env_ids is None else np.asarray(env_ids)
        if self.camera is not None:
            from dydex.vision.labels import mask_visible

            new, mask = self.camera.render(env, ids)
            self.visible[ids] = mask_visible(mask, 1)
        else:
            new = env.geometric_features(env, ids)
        if self.frames is None:
            self.frames = np.zeros((env.num_envs, *new.shape[1:]), dtype=new.dtype)
        self.frames[ids] = new
        return np.zeros((len(ids), env.layout.obs["thrower"].size("f")))

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()


def make_sensor_source(env: Any) -> SensorFrames:
    return SensorFrames(env)


@dataclass
class DeploySimConfig:
    """Drive the simulated robot through the deployment runtime; count success and interventions."""

    export: Path = Path("out/export/mappo_rgb")
    """An export folder (`dydex export --out`)."""
    objects: str = "train"
    """"train", "unseen", "all", catalogue names (comma-separated) or a user object file."""
    episodes: int = 20
    """Episodes per object (and per fault)."""
    seed: int = 0
    """Seed of the env, as `dydex eval --seed` (>= 0)."""
    randomization: bool = True
    """Domain randomisation on (as `dydex eval`)."""
    envs_per_object: int = 50
    """Parallel simulated robots per object, as `dydex eval --envs-per-object`."""
    faults: tuple[str, ...] = ("none",)
    """Scenarios, each run on the same seeds: "none" (nominal) and any of the faults
    (drop_frames, freeze_frame, latency_spike, nan_joint, heavy_object)."""
    fault: FaultConfig = field(default_factory=FaultConfig)
    """Sizes of the faults."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    """The runtime's safety limits."""
    eval: bool = False
    """Also run `dydex eval` of the export's checkpoint on the same objects, seed and episodes."""
    threads: int = 1
    """onnxruntime threads per model."""
    out: Path = Path("out/deploy_sim")
    """Directory for deploy.json and deploy.md."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        for name in ("episodes", "envs_per_object", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"DeploySimConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ValueError(f"DeploySimConfig.seed must be >= 0, got {self.seed}")
        if not self.faults:
            raise ValueError("DeploySimConfig.faults must name at least one scenario, e.g. none")
        check_faults(tuple(self.faults))


def sim_env(manifest: Manifest, cfg: DeploySimConfig, fault: str):
    """The simulated robot's env and the episodes of each of its envs (`eval.episode_budgets`)."""
    from dydex.assets.objects import resolve_objects
    from dydex.envs.config import EnvConfig
    from dydex.envs.handover import HandoverEnv
    from dydex.eval.evaluate import episode_budgets
    from dydex.serialize import from_jsonable

    if "sim_env" not in manifest.data:
        raise ValueError(f"{manifest.root}: the manifest has no sim_env; export again with this version")
    base = from_jsonable(EnvConfig, manifest.data["sim_env"], "manifest.json sim_env", strict=False)
    names = resolve_objects(cfg.objects)
    per_object = min(cfg.envs_per_object, cfg.episodes)
    rand = dataclasses.replace(base.randomization, enabled=cfg.randomization)
    if fault == "heavy_object":
        m = cfg.fault.heavy_mass
        rand = dataclasses.replace(
            rand, object_mass=True, object_mass_range=(m, m), user_mass_scale_range=(1, 1)
        )
        if not cfg.randomization:
            raise ValueError(
                "DeploySimConfig.faults: heavy_object sets the mass through randomisation; keep it on"
            )
    env_cfg = dataclasses.replace(
        base,
        num_envs=per_object * len(names),
        objects=cfg.objects,
        randomization=rand,
        feature_source=SOURCE,
        action_filter=(1.0, 1.0),  # the runtime filters the arm commands
        catch_start_prob=0.0,
    )
    env = HandoverEnv(env_cfg, seed=cfg.seed)
    cam = manifest.data.get("camera") or {}
    env.feature_source.configure((cam["width"], cam["height"]) if manifest.feature_mode == "rgb" else None)
    return env, episode_budgets(cfg.episodes, cfg.envs_per_object, len(names))


def normalised(runtime: Runtime, cmd: Commands, agent: str) -> np.ndarray:
    """The env's normalised action (Eq. 1 inverted) for one agent's command. Shape: (13,)."""
    m = runtime.manifest.agent(agent)
    arm, hand = m["action"]["arm"], m["action"]["hand"]
    out = np.zeros(max(arm[1], hand[1]))
    out[arm[0] : arm[1]] = cmd.arm_velocity[agent] / runtime.v_max[agent]
    lo, hi = runtime.hand_lo[agent], runtime.hand_hi[agent]
    out[hand[0] : hand[1]] = 2.0 * (cmd.hand_position[agent] - lo) / (hi - lo) - 1.0
    return out


def limit_violations(runtime: Runtime, cmd: Commands, previous: dict[str, np.ndarray]) -> int:
    """Joints whose command breaks a limit of the runtime's safety config: not finite, faster than
    the velocity limit, a step change above a_max * dt, a hand target out of range."""
    cfg, bad = runtime.safety, 0
    for a in runtime.agents:
        v, h = cmd.arm_velocity[a], cmd.hand_position[a]
        vmax = runtime.v_max[a]
        tol = 1e-9
        bad += int(np.sum(~np.isfinite(v)) + np.sum(~np.isfinite(h)))
        bad += int(np.sum(np.abs(v) > cfg.velocity_scale * vmax + tol))
        bad += int(np.sum(np.abs(v - previous[a]) > vmax / cfg.accel_time * runtime.dt + tol))
        bad += int(np.sum((h < runtime.hand_lo[a] - tol) | (h > runtime.hand_hi[a] + tol)))
    return bad


def run_scenario(manifest: Manifest, cfg: DeploySimConfig, fault: str) -> dict[str, Any]:
    """Whole episodes in every simulated robot under one scenario. Returns the eval-style table,
    intervention totals (steps each rule acted on), held steps, injected steps and violations."""
    from tqdm import tqdm

    from dydex.envs.handover import FAILURES
    from dydex.eval.metrics import Outcome, summarise

    env, per_env = sim_env(manifest, cfg, fault)
    n, names = env.num_envs, [o.name for o in env.objects]
    first = Runtime(manifest, cfg.safety, cfg.threads)
    runtimes = [first] + [first.clone() for _ in range(n - 1)]
    rngs = np.random.default_rng(cfg.seed).spawn(n)
    injectors = [FaultInjector(fault, cfg.fault, first.dt, r) for r in rngs]
    source = env.feature_source
    q_part = {a: env.layout.obs[a]["q"] for a in first.agents}
    finished = np.zeros(n, dtype=int)
    clock = np.zeros(n)  # each robot's own clock (s); it keeps running across episodes
    outcomes: list[Outcome] = []
    episode_acts = [dict.fromkeys(RULES, 0) for _ in range(n)]
    nominal_clean = 0
    held = violations = 0
    bar = tqdm(
        total=int(per_env.sum()), desc=f"deploy sim ({fault})", disable=not cfg.progress, dynamic_ncols=True
    )
    env.reset(seed=cfg.seed)
    try:
        while (finished < per_env).any():
            obs = env.last_obs
            qdot = {a: env.joint_vel(a) for a in first.agents}
            actions = {a: np.zeros((n, env.layout.action[a].dim)) for a in first.agents}
            step = env.episode_length.copy()
            for i in range(n):
                rt = runtimes[i]
                clock[i] += rt.dt
                t = clock[i]
                packet = injectors[i](
                    Packet(source.frames[i].copy(), {a: obs[a][i, q_part[a]] for a in rt.agents}, t, t),
                    int(step[i]),
                )
                previous = dict(rt.last_velocity)
                cmd = rt.step(
                    packet.frame,
                    packet.q,
                    {a: qdot[a][i] for a in rt.agents},
                    env.target[i],
                    t,
                    frame_time=packet.frame_time,
                    joint_time=packet.joint_time,
                )
                violations += limit_violations(rt, cmd, previous)
                held += cmd.hold
                for k, v in cmd.interventions.items():
                    episode_acts[i][k] += v
                for a in rt.agents:
                    actions[a][i] = normalised(rt, cmd, a)
            _, _, _, _, info = env.step(actions)
            for i in np.flatnonzero(info["done"]):
                if finished[i] < per_env[i]:
                    failures = tuple(f for f in FAILURES if info["failure_masks"][f][i])
                    outcomes.append(
                        Outcome(
                            names[env.object_index[i]],
                            bool(info["hit"][i]),
                            bool(info["success"][i]),
                            int(info["episode_length"][i]),
                            failures,
                        )
                    )
                    nominal_clean += not any(episode_acts[i].values())
                    finished[i] += 1
                    bar.update(1)
                episode_acts[i] = dict.fromkeys(RULES, 0)
                runtimes[i].reset()
                injectors[i].reset()
    finally:
        bar.close()
        env.close()
    totals = {k: sum(r.totals[k] for r in runtimes) for k in RULES}
    return {
        "fault": fault,
        "table": summarise(outcomes, names),
        "episodes": len(outcomes),
        "episodes_without_intervention": nominal_clean,
        "interventions": totals,
        "steps": sum(r.steps for r in runtimes),
        "held_steps": int(held),
        "injected_steps": sum(j.injected for j in injectors),
        "limit_violations": int(violations),
    }


def binomial_z(p1: float, n1: int, p2: float, n2: int) -> float:
    """Two-proportion z statistic (pooled); |z| < 1.96: equal within binomial noise at 95 %."""
    pooled = (p1 * n1 + p2 * n2) / (n1 + n2)
    se = math.sqrt(max(pooled * (1 - pooled) * (1 / n1 + 1 / n2), 1e-12))
    return (p1 - p2) / se


def deploy_sim(cfg: DeploySimConfig) -> dict[str, Any]:
    """Run every scenario (and `dydex eval` with --eval); write deploy.json and deploy.md."""
    from dydex.deploy.report import markdown

    manifest = read_manifest(cfg.export)
    result: dict[str, Any] = {
        "export": str(cfg.export),
        "checkpoint": manifest.data.get("checkpoint"),
        "objects": cfg.objects,
        "episodes_per_object": cfg.episodes,
        "seed": cfg.seed,
        "randomization": cfg.randomization,
        "safety": dataclasses.asdict(cfg.safety),
        "fault_sizes": dataclasses.asdict(cfg.fault),
        "scenarios": {f: run_scenario(manifest, cfg, f) for f in cfg.faults},
    }
    if cfg.eval:
        from dydex.eval.evaluate import EvalConfig, evaluate

        ev = evaluate(
            EvalConfig(
                checkpoint=Path(manifest.data["checkpoint"]),
                objects=cfg.objects,
                episodes=cfg.episodes,
                seed=cfg.seed,
                randomization=cfg.randomization,
                envs_per_object=cfg.envs_per_object,
                human_policy=None,
                out=Path(cfg.out) / "eval",
                progress=cfg.progress,
            )
        )
        result["eval"] = {"table": ev["table"]}
        if "none" in result["scenarios"]:
            n = result["eval"]["table"]["average"]["episodes"]
            mine = result["scenarios"]["none"]["table"]["average"]
            theirs = ev["table"]["average"]
            result["parity"] = {
                "deploy_success": mine["success_rate"],
                "eval_success": theirs["success_rate"],
                "deploy_hit": mine["hit_rate"],
                "eval_hit": theirs["hit_rate"],
                "z_success": binomial_z(mine["success_rate"], n, theirs["success_rate"], n),
                "z_hit": binomial_z(mine["hit_rate"], n, theirs["hit_rate"], n),
            }
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "deploy.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "deploy.md").write_text(markdown(result) + "\n")
    return result


def run(cfg: DeploySimConfig) -> str:
    """`dydex deploy sim`: run, print the tables, say where the files went."""
    from dydex.deploy.report import markdown

    result = deploy_sim(cfg)
    return markdown(result) + f"\nwritten: {cfg.out}/deploy.md, deploy.json"


__all__ = ["FAULTS", "DeploySimConfig", "deploy_sim", "make_sensor_source", "run"]
