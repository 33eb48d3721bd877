"""The trainer: learning progress, exact resume, data-parallel replicas."""

import csv
import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import torch

from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.rl.config import MAPPOConfig, TrainConfig
from dydex.rl.trainer import Trainer, train


def tiny(tmp_path, **kw) -> TrainConfig:
    env = EnvConfig(
        num_envs=8, objects="cube", num_threads=1, randomization=RandomizationConfig(enabled=False)
    )
    algo = MAPPOConfig(
        hidden=(32, 32), epochs=2, minibatch_size=128, rollout_steps=16, lambda_reg=0.0, lr=1e-3
    )
    base = {
        "env": env,
        "algo": algo,
        "iterations": 3,
        "log_dir": tmp_path,
        "checkpoint_every": 1,
        "torch_threads": 1,
    }
    return TrainConfig(**(base | kw))


def _params(trainer):
    return {f"{a}.{k}": v.clone() for a, ag in trainer.agents.items() for k, v in ag.state_dict().items()}


def test_resume_reproduces_the_next_iteration_exactly(tmp_path):
    full = Trainer(tiny(tmp_path, iterations=3, run_name="full"))
    full.train()
    killed = Trainer(tiny(tmp_path, iterations=2, run_name="killed"))
    killed.train()
    # A row the killed run logged after its last checkpoint: it is run again, so it is dropped.
    progress = tmp_path / "killed" / "progress.csv"
    last = progress.read_text().splitlines()[-1].split(",")
    with progress.open("a") as f:
        f.write(",".join(["3", *last[1:]]) + "\n")
    resumed = Trainer(tiny(tmp_path, iterations=3, resume=tmp_path / "killed"))
    resumed.train()
    a, b = _params(full), _params(resumed)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    rows = list(csv.DictReader((tmp_path / "killed" / "progress.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert (tmp_path / "killed" / "config.json").exists()


def test_warm_start_of_chosen_agents_only(tmp_path):
    source = Trainer(tiny(tmp_path, iterations=2, run_name="source", seed=1))
    source.train()
    ckpt = tmp_path / "source" / "checkpoint.pt"
    fresh = Trainer(tiny(tmp_path, iterations=0, run_name="fresh", seed=2))
    warm = Trainer(
        tiny(tmp_path, iterations=0, run_name="warm", seed=2, init_from=ckpt, init_agents=("thrower",))
    )
    for k, v in source.agents["thrower"].state_dict().items():
        assert torch.equal(warm.agents["thrower"].state_dict()[k], v), k
    for k, v in fresh.agents["catcher"].state_dict().items():
        assert torch.equal(warm.agents["catcher"].state_dict()[k], v), k  # as initialised, not loaded
    try:
        Trainer(tiny(tmp_path, iterations=0, run_name="bad", init_from=ckpt, init_agents=("pitcher",)))
    except ValueError as e:
        assert "TrainConfig.init_agents must be among" in str(e)
    else:
        raise AssertionError("an unknown agent name was accepted")


def test_curriculum_episodes_are_left_out_of_the_rates(tmp_path):
    # 6-step episodes, all starting with the object in the catcher's palm: none is a handover.
    env = EnvConfig(
        num_envs=8,
        objects="cube",
        num_threads=1,
        catch_start_prob=1.0,
        episode_length_s=0.1,
        randomization=RandomizationConfig(enabled=False),
    )
    _, stats = Trainer(tiny(tmp_path, iterations=1, run_name="curriculum", env=env)).collect()
    assert stats["episodes"]["count"] == 0
    _, stats = Trainer(
        tiny(tmp_path, iterations=1, run_name="plain", env=dataclasses.replace(env, catch_start_prob=0.0))
    ).collect()
    assert stats["episodes"]["count"] >= 8  # 16 steps of 6-step episodes: every env finished one


def test_short_training_improves_the_return(tmp_path):
    cfg = tiny(
        tmp_path,
        iterations=25,
        run_name="learn",
        env=EnvConfig(
            num_envs=16,
            objects="cube",
            num_threads=1,
            episode_length_s=0.5,
            randomization=RandomizationConfig(enabled=False),
        ),
        algo=MAPPOConfig(
            hidden=(64, 64),
            epochs=4,
            minibatch_size=256,
            rollout_steps=30,
            lambda_reg=0.0,
            lr=1e-3,
            init_std=0.5,
        ),
        checkpoint_every=100,
    )
    run = train(cfg)
    rows = list(csv.DictReader((run / "progress.csv").open()))
    first = sum(float(r["charts/episode_return"]) for r in rows[:5]) / 5
    last = sum(float(r["charts/episode_return"]) for r in rows[-5:]) / 5
    assert last > first + 0.5, (first, last)


def test_two_process_run_keeps_replicas_identical(tmp_path):
    # torchrun ships with the pinned torch, next to this interpreter.
    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent))
    assert torchrun is not None, "torchrun not found beside the Python interpreter"
    worker = Path(__file__).with_name("dist_worker.py")
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    subprocess.run(
        [torchrun, "--standalone", "--nproc-per-node", "2", str(worker), str(tmp_path)],
        check=True,
        env=env,
        timeout=240,
        capture_output=True,
    )
    a = torch.load(tmp_path / "rank0.pt")
    b = torch.load(tmp_path / "rank1.pt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # The ranks stepped different envs (different seeds), so their data differed.
    assert not torch.equal(torch.load(tmp_path / "obs0.pt"), torch.load(tmp_path / "obs1.pt"))
