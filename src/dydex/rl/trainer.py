"""`dydex train`: collect rollouts from the batched env and update the agents, with logs,
atomic checkpoints, exact resume and optional torch.distributed data parallelism.

Example:
    dydex train cpu --iterations 200
    dydex train --resume runs/handover__cpu__0__20261212-190000
    torchrun --nproc-per-node 2 -m dydex.cli train cpu   # gloo on CPU, nccl on GPU

A run directory `{task}__{profile}__{seed}__{time}` holds `config.json` (the resolved config),
`progress.csv`, TensorBoard event files and `checkpoint.pt` (rewritten atomically: written to a
temporary file, then renamed). `--resume` takes the run's config.json and restores networks,
optimisers, normalisers, the env's full state and every generator, so the next iteration is the
one the killed run would have run. SIGTERM or Ctrl-C (SIGINT) stops a run after the iteration in
progress and writes a checkpoint first; a second signal exits at once (the last checkpoint stays).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

from dydex.checkpoints import load, require_keys
from dydex.envs.handover import FAILURES, HandoverEnv
from dydex.rl import distributed as dist
from dydex.rl.algorithm import learning_env, make_algorithm
from dydex.rl.config import TrainConfig, resume_changes
from dydex.runs import CHECKPOINT, RunLogger, save_checkpoint
from dydex.serialize import to_jsonable, write_json

TASK = "handover"


class TrainingStopped(Exception):
    """A run stopped by SIGTERM or SIGINT after writing its checkpoint; `dydex train --resume
    run_dir` continues it."""

    def __init__(self, run_dir: Path, signum: int, iteration: int) -> None:
        self.run_dir, self.signum, self.iteration = run_dir, signum, iteration
        name = signal.Signals(signum).name
        super().__init__(
            f"stopped by {name} after iteration {iteration}; checkpoint written to "
            f"{run_dir / 'checkpoint.pt'} (continue with: dydex train --resume {run_dir})"
        )


class _StopOnSignal:
    """While active, SIGTERM and SIGINT set `signum` instead of killing the process, so the loop
    can finish its iteration and write a checkpoint; a second signal exits at once. Signal handlers
    exist in the main thread only: elsewhere this does nothing."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> _StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum: int, frame) -> None:
        if self.signum is not None:  # the second one: the default action, which ends the process now
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.signum = signum
        print(
            f"\n{signal.Signals(signum).name}: stopping after this iteration and writing a checkpoint "
            "(send it again to exit at once)",
            file=sys.stderr,
            flush=True,
        )

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


class Trainer:
    """One training run (one process of it, under torchrun)."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.device = dist.resolve_device(cfg.device)  # the networks' and rollouts' device
        self.rank, self.world = dist.setup(self.device)
        self.cfg = cfg
        # On resume: refuse any setting that is not the run's own, except the budget (see TrainConfig.resume).
        self.resume_changes = resume_changes(cfg) if cfg.resume is not None else {}
        algo = cfg.algo
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)  # identical initial networks on every rank
        self.env = HandoverEnv(cfg.env, seed=cfg.seed + 1000 * self.rank)
        # The learner's view of the task: the env itself, or the single-agent ablation's view of it.
        self.view = learning_env(algo.algo, self.env)
        self.generator = torch.Generator().manual_seed(cfg.seed + 7919 * self.rank)
        self.algorithm = make_algorithm(
            algo.algo,
            self.view,
            algo,
            device=self.device,
            generator=self.generator,
            say=self._say,
            reduce=dist.allreduce_sum if self.world > 1 else None,
            allreduce=dist.allreduce_mean_grads if self.world > 1 else None,
        )
        if cfg.init_from is not None and cfg.resume is None:
            blob = load(cfg.init_from, "TrainConfig.init_from")
            require_keys(blob, ("agents",), cfg.init_from, "TrainConfig.init_from")
            self.algorithm.warm_start(blob["agents"], cfg.init_agents)
        dist.broadcast_parameters(self.algorithm.modules())
        self.iteration = 0
        self.samples = 0
        self.elapsed = 0.0
        self.run_dir = self._make_run_dir()
        self._obs = None
        self._episode_return = np.zeros(self.env.num_envs)

    # ------------------------------------------------------------------ setup

    def _say(self, msg: str) -> None:
        if self.rank == 0:
            print(msg, flush=True)

    def _make_run_dir(self) -> Path:
        cfg = self.cfg
        if cfg.resume is not None:
            run_dir = Path(cfg.resume)
            if self.rank == 0 and self.resume_changes:
                # The budget changed on resume: config.json says what the run now is, and since when.
                saved = json.loads((run_dir / "config.json").read_text())
                resolved = to_jsonable(cfg) | {
                    k: saved[k] for k in ("world_size", "lambda_reg_effective") if k in saved
                }
                resolved["resume"] = saved.get("resume")
                resolved["resumed"] = saved.get("resumed", []) + [
                    {"changes": to_jsonable(self.resume_changes)}
                ]
                write_json(run_dir / "config.json", resolved)
            return run_dir
        name = cfg.run_name or f"{TASK}__{cfg.profile}__{cfg.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
        run_dir = Path(cfg.log_dir) / name
        if self.rank == 0:
            run_dir.mkdir(parents=True, exist_ok=True)
            resolved = to_jsonable(cfg) | {"world_size": self.world} | self.algorithm.recorded
            write_json(run_dir / "config.json", resolved)
        return run_dir

    # ------------------------------------------------------------------ acting

    def _tensor(self, x: np.ndarray, dtype=torch.float32) -> torch.Tensor:
        return torch.as_tensor(x, dtype=dtype, device=self.device)

    def collect(self) -> dict:
        """One rollout of T steps, handed to the algorithm step by step. Returns episode statistics."""
        env, view, T, N = self.env, self.view, self.cfg.algo.rollout_steps, self.env.num_envs
        if self._obs is None:
            self._obs = env.last_obs if env.last_obs is not None else env.reset()
        shared = env.possible_agents[0]  # the task's reward and dones are the same for every agent
        episodes = {"success": 0, "hit": 0, "count": 0, "return": [], "length": []}
        fails = dict.fromkeys(FAILURES, 0)
        reward_terms: dict[str, float] = {}
        timing = {"sim": 0.0, "inference": 0.0}
        unstable = 0
        for _ in range(T):
            t0 = time.perf_counter()
            obs_t = {a: self._tensor(o) for a, o in view.agent_obs(self._obs).items()}
            actions = self.algorithm.act(obs_t, self._tensor(env.state()))
            t1 = time.perf_counter()
            actions_np = {a: x.cpu().numpy().astype(np.float64) for a, x in actions.items()}
            obs, rew, term, trunc, info = env.step(view.task_actions(actions_np))
            t2 = time.perf_counter()
            done = info["done"]
            nxt = env.state()
            if done.any():
                nxt[done] = info["final_state"][done]
            self.algorithm.process_step(
                self._tensor(rew[shared]),
                self._tensor(term[shared], torch.bool),
                self._tensor(trunc[shared], torch.bool),
                self._tensor(nxt),
            )
            self._episode_return += rew[shared]
            if done.any():
                # Curriculum episodes that started with the object in the catcher's palm are not
                # handovers: they are left out of the episode statistics.
                handover = done & ~info["catch_start"]
                episodes["count"] += int(handover.sum())
                episodes["success"] += int(info["success"][handover].sum())
                episodes["hit"] += int(info["hit"][handover].sum())
                episodes["return"] += self._episode_return[handover].tolist()
                episodes["length"] += info["episode_length"][handover].tolist()
                self._episode_return[done] = 0.0
            for k, v in info["failures"].items():
                fails[k] += v
            for k, v in info["reward_terms"].items():
                reward_terms[k] = reward_terms.get(k, 0.0) + float(v.mean()) / T
            unstable += info["unstable"]
            self._obs = obs
            timing["inference"] += t1 - t0
            timing["sim"] += t2 - t1
        self.samples += T * N * self.world
        return {
            "episodes": episodes,
            "failures": fails,
            "reward_terms": reward_terms,
            "timing": timing,
            "unstable": unstable,
        }

    def learn(self) -> dict[str, float]:
        """The algorithm's update on the rollout just collected. Returns its metrics."""
        return self.algorithm.update()

    # ------------------------------------------------------------------ checkpoints

    checkpoint_state_keys = (
        "iteration",
        "samples",
        "elapsed",
        "agents",
        "optimizers",
        "generator",
        "torch_rng",
        "env",
        "obs",
        "episode_return",
    )

    def checkpoint_state(self) -> dict:
        """The algorithm's name and state ("agents", "optimizers") beside the run's own: counters,
        generators, the env (`load` reads checkpoints written before the name was recorded too)."""
        return {
            "iteration": self.iteration,
            "samples": self.samples,
            "elapsed": self.elapsed,
            "algorithm": self.algorithm.name,
            **self.algorithm.state_dict(),
            "generator": self.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
            "env": self.env.state_dict(),
            "obs": self._obs,
            "episode_return": self._episode_return.copy(),
        }

    def save(self) -> Path:
        """Write `checkpoint.pt` atomically, and `checkpoint_{iteration}.pt` every
        `keep_checkpoint_every` iterations (rank 0; other ranks' env states are not kept)."""
        if self.rank != 0:
            return self.run_dir / CHECKPOINT
        return save_checkpoint(
            self.checkpoint_state(), self.run_dir, self.iteration, self.cfg.keep_checkpoint_every
        )

    def load(self, path: Path) -> None:
        ckpt = load(path, "TrainConfig.resume: checkpoint")
        require_keys(ckpt, tuple(self.checkpoint_state_keys), path, "TrainConfig.resume: checkpoint")
        saved = ckpt.get("algorithm", self.algorithm.name)
        if saved != self.algorithm.name:
            raise ValueError(
                f"{path} was written by algorithm {saved!r}, this run trains {self.algorithm.name!r}"
            )
        self.algorithm.load_state_dict(ckpt)
        self.generator.set_state(ckpt["generator"])
        torch.set_rng_state(ckpt["torch_rng"])
        self.env.load_state_dict(ckpt["env"])
        self._obs = ckpt["obs"]
        self._episode_return = ckpt["episode_return"]
        self.iteration, self.samples, self.elapsed = ckpt["iteration"], ckpt["samples"], ckpt["elapsed"]

    # ------------------------------------------------------------------ loop

    def train(self) -> Path:
        """Run until `iterations` (or the time budget) and return the run directory.

        Raises TrainingStopped after writing the checkpoint when SIGTERM or SIGINT stopped the run.
        """
        with _StopOnSignal() as stop:
            self._loop(stop)
        if stop.signum is not None:
            raise TrainingStopped(self.run_dir, stop.signum, self.iteration)
        return self.run_dir

    def _stop_requested(self, stop: _StopOnSignal) -> bool:
        """Whether any rank got a stop signal (all ranks stop after the same iteration)."""
        asked = stop.signum is not None
        if self.world > 1:
            asked = bool(dist.allreduce_sum(torch.tensor([float(asked)])).item() > 0)
        return asked

    def _loop(self, stop: _StopOnSignal) -> None:
        from tqdm import tqdm

        cfg = self.cfg
        if cfg.resume is not None:
            self.load(Path(cfg.resume) / "checkpoint.pt")
        logger = RunLogger(self.run_dir, keep_until=self.iteration) if self.rank == 0 else None
        bar = tqdm(total=cfg.iterations, initial=self.iteration, disable=self.rank != 0, dynamic_ncols=True)
        start = time.perf_counter() - self.elapsed
        while self.iteration < cfg.iterations:
            t0 = time.perf_counter()
            stats = self.collect()
            t1 = time.perf_counter()
            metrics = self.learn()
            t2 = time.perf_counter()
            self.iteration += 1
            self.elapsed = time.perf_counter() - start
            ep = stats["episodes"]
            n_ep = max(ep["count"], 1)
            metrics |= {
                "charts/success_rate": ep["success"] / n_ep,
                "charts/hit_rate": ep["hit"] / n_ep,
                "charts/episodes": ep["count"],
                "charts/episode_return": float(np.mean(ep["return"])) if ep["return"] else float("nan"),
                "charts/episode_length": float(np.mean(ep["length"])) if ep["length"] else float("nan"),
                "charts/samples": self.samples,
                "charts/wall_clock_s": self.elapsed,
                "perf/fps": cfg.algo.rollout_steps * self.env.num_envs * self.world / (t2 - t0),
                "perf/sim_s": stats["timing"]["sim"],
                "perf/inference_s": stats["timing"]["inference"],
                "perf/update_s": t2 - t1,
                "env/unstable": stats["unstable"],
            }
            metrics |= {f"reward/{k}": v for k, v in stats["reward_terms"].items()}
            metrics |= {f"failure/{k}": v / n_ep for k, v in stats["failures"].items()}
            if logger is not None:
                logger.log(self.iteration, metrics)
            bar.update(1)
            bar.set_postfix(
                sps=f"{metrics['perf/fps']:.0f}",
                success=f"{metrics['charts/success_rate']:.2f}",
                hit=f"{metrics['charts/hit_rate']:.2f}",
            )
            out_of_time = cfg.time_budget_s > 0 and self.elapsed >= cfg.time_budget_s
            stopping = self._stop_requested(stop)
            if self.iteration % cfg.checkpoint_every == 0 or self.iteration == cfg.iterations or out_of_time:
                self.save()
            if out_of_time or stopping:
                if stopping and stop.signum is None:  # another rank was signalled: stop with it
                    stop.signum = signal.SIGTERM
                break
        bar.close()
        if logger is not None:
            logger.close()
        self.save()


def train(cfg: TrainConfig) -> Path:
    """Library entry point of `dydex train`."""
    return Trainer(cfg).train()
