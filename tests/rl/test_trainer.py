"""The trainer: learning progress, exact resume, data-parallel replicas."""

import csv
import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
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
    agents = trainer.algorithm.agents
    return {f"{a}.{k}": v.clone() for a, ag in agents.items() for k, v in ag.state_dict().items()}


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


def test_checkpoint_history_keeps_every_nth_iteration(tmp_path):
    run = Trainer(tiny(tmp_path, iterations=4, run_name="hist", keep_checkpoint_every=2)).train()
    assert sorted(p.name for p in run.glob("checkpoint*")) == [
        "checkpoint.pt",
        "checkpoint_2.pt",
        "checkpoint_4.pt",
    ]
    assert torch.load(run / "checkpoint_2.pt", weights_only=False)["iteration"] == 2


def test_warm_start_of_chosen_agents_only(tmp_path):
    source = Trainer(tiny(tmp_path, iterations=2, run_name="source", seed=1))
    source.train()
    ckpt = tmp_path / "source" / "checkpoint.pt"
    fresh = Trainer(tiny(tmp_path, iterations=0, run_name="fresh", seed=2))
    warm = Trainer(
        tiny(tmp_path, iterations=0, run_name="warm", seed=2, init_from=ckpt, init_agents=("thrower",))
    )
    for k, v in source.algorithm.agents["thrower"].state_dict().items():
        assert torch.equal(warm.algorithm.agents["thrower"].state_dict()[k], v), k
    for k, v in fresh.algorithm.agents["catcher"].state_dict().items():
        assert torch.equal(warm.algorithm.agents["catcher"].state_dict()[k], v), (
            k
        )  # as initialised, not loaded
    try:
        Trainer(tiny(tmp_path, iterations=0, run_name="bad", init_from=ckpt, init_agents=("pitcher",)))
    except ValueError as e:
        assert "TrainConfig.init_agents must be among" in str(e)
    else:
        raise AssertionError("an unknown agent name was accepted")
    # A checkpoint of other network sizes (a merge is K times wider) is named, not a torch error.
    wider = dataclasses.replace(tiny(tmp_path).algo, hidden=(64, 64))
    with pytest.raises(ValueError, match=r"init_from: its thrower's actor.net.0.weight is \(32, "):
        Trainer(tiny(tmp_path, iterations=0, run_name="wide", init_from=ckpt, algo=wider))
    # With the catcher alone wider, the thrower's warm start is exact; an unknown agent is named.
    mixed = dataclasses.replace(wider, hidden=(32, 32), agent_hidden={"catcher": (64, 64)})
    warm = Trainer(
        tiny(tmp_path, iterations=0, run_name="mixed", init_from=ckpt, algo=mixed, init_agents=("thrower",))
    )
    assert warm.algorithm.agents["catcher"].critic.net[0].out_features == 64
    assert torch.equal(
        warm.algorithm.agents["thrower"].actor.net[0].weight,
        source.algorithm.agents["thrower"].actor.net[0].weight,
    )
    with pytest.raises(ValueError, match=r"MAPPOConfig.agent_hidden names \['pitcher'\]"):
        Trainer(
            tiny(
                tmp_path,
                iterations=0,
                run_name="bad2",
                algo=dataclasses.replace(wider, agent_hidden={"pitcher": (4,)}),
            )
        )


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
    stats = Trainer(tiny(tmp_path, iterations=1, run_name="curriculum", env=env)).collect()
    assert stats["episodes"]["count"] == 0
    stats = Trainer(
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


def test_run_config_round_trips_and_resume_refuses_other_settings(tmp_path):
    from dydex.rl.config import load_run_config, resume_changes

    cfg = tiny(tmp_path, iterations=1, run_name="own", seed=3)
    Trainer(cfg).train()
    own = load_run_config(tmp_path / "own")
    assert own == dataclasses.replace(cfg, resume=tmp_path / "own")  # every field, nested ones too
    assert resume_changes(dataclasses.replace(own, iterations=4, torch_threads=2)) == {
        "iterations": [1, 4],
        "torch_threads": [1, 2],
    }
    other_env = dataclasses.replace(own, env=dataclasses.replace(own.env, num_envs=2))
    with pytest.raises(ValueError, match=r"env.num_envs \(8 -> 2\)"):
        Trainer(other_env)


def test_sigterm_writes_a_checkpoint_and_the_bare_resume_goes_on_exactly(tmp_path, monkeypatch):
    import signal

    from dydex.rl.config import load_run_config
    from dydex.rl.trainer import TrainingStopped

    full = Trainer(tiny(tmp_path, iterations=3, run_name="full"))
    full.train()
    learn = Trainer.learn

    def learn_then_signal(self):
        out = learn(self)
        if self.iteration == 1:  # during the second iteration
            signal.raise_signal(signal.SIGTERM)
        return out

    monkeypatch.setattr(Trainer, "learn", learn_then_signal)
    with pytest.raises(TrainingStopped, match="stopped by SIGTERM after iteration 2"):
        Trainer(tiny(tmp_path, iterations=3, run_name="term", checkpoint_every=100)).train()
    assert torch.load(tmp_path / "term" / "checkpoint.pt", weights_only=False)["iteration"] == 2
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is gone after the run
    monkeypatch.setattr(Trainer, "learn", learn)
    resumed = Trainer(load_run_config(tmp_path / "term"))
    resumed.train()
    a, b = _params(full), _params(resumed)
    for k in a:
        assert torch.equal(a[k], b[k]), k


CLI_TINY = [
    "--env.num-envs", "8", "--env.objects", "cube", "--env.num-threads", "1",
    "--env.randomization.no-enabled", "--algo.hidden", "32", "32", "--algo.epochs", "2",
    "--algo.minibatch-size", "64", "--algo.rollout-steps", "16", "--algo.lambda-reg", "0",
    "--algo.lr", "0.001", "--torch-threads", "1", "--iterations", "30",
]  # fmt: skip
# Columns of progress.csv that depend on the wall clock, not on the computation.
TIMED = ("perf/", "charts/wall_clock_s")


def _deterministic_rows(run: Path) -> list[dict]:
    rows = list(csv.DictReader((run / "progress.csv").open()))
    return [{k: v for k, v in r.items() if not k.startswith(TIMED)} for r in rows]


def _start(tmp_path: Path, name: str, *extra: str) -> subprocess.Popen:
    args = ["train", "cpu", *CLI_TINY, "--log-dir", str(tmp_path), "--run-name", name, *extra]
    return subprocess.Popen(
        [sys.executable, "-m", "dydex.cli", *args],
        stdout=subprocess.DEVNULL,
        stderr=(tmp_path / f"{name}.err").open("w"),
        env=os.environ | {"OMP_NUM_THREADS": "1"},
    )


def _wait_for_rows(proc: subprocess.Popen, run: Path, rows: int, timeout: float = 120.0) -> None:
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        path = run / "progress.csv"
        if path.exists() and len(path.read_text().splitlines()) > rows:
            return
        time.sleep(0.005)
    raise AssertionError(f"{run}: no {rows} logged iterations while the run was alive")


def test_bare_cli_resume_after_kill_9_and_sigterm_matches_the_uninterrupted_run(tmp_path):
    import signal
    import time

    from dydex import cli

    cli.main(["train", "cpu", *CLI_TINY, "--log-dir", str(tmp_path), "--run-name", "full"])
    full = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=False)

    killed = _start(tmp_path, "killed", "--checkpoint-every", "1")
    _wait_for_rows(killed, tmp_path / "killed", 3)
    killed.send_signal(signal.SIGKILL)
    assert killed.wait(60) == -signal.SIGKILL
    # SIGTERM: no periodic checkpoint before the end, so the one there was written on the signal.
    termed = _start(tmp_path, "termed", "--checkpoint-every", "1000")
    _wait_for_rows(termed, tmp_path / "termed", 3)
    termed.send_signal(signal.SIGTERM)
    assert termed.wait(60) == 128 + signal.SIGTERM
    assert "stopped by SIGTERM after iteration" in (tmp_path / "termed.err").read_text()
    for name in ("killed", "termed"):
        run = tmp_path / name
        stopped_at = torch.load(run / "checkpoint.pt", weights_only=False)["iteration"]
        assert 1 <= stopped_at < 30, (name, stopped_at)
        if name == "termed":
            assert stopped_at == len(_deterministic_rows(run))  # every logged iteration was kept
        done = subprocess.run(
            [sys.executable, "-m", "dydex.cli", "train", "--resume", str(run)],
            capture_output=True,
            env=os.environ | {"OMP_NUM_THREADS": "1"},
            timeout=240,
        )
        assert done.returncode == 0, done.stderr.decode()[-2000:]
        resumed = torch.load(run / "checkpoint.pt", weights_only=False)
        assert resumed["iteration"] == 30
        for agent, state in full["agents"].items():
            for k, v in state.items():
                assert torch.equal(v, resumed["agents"][agent][k]), (name, agent, k)
        assert _deterministic_rows(run) == _deterministic_rows(tmp_path / "full"), name

    # A second signal does not wait for the iteration: the process ends on it at once.
    twice = _start(tmp_path, "twice", "--checkpoint-every", "1000")
    _wait_for_rows(twice, tmp_path / "twice", 2)
    twice.send_signal(signal.SIGTERM)
    err = tmp_path / "twice.err"
    while "stopping after this iteration" not in err.read_text() and twice.poll() is None:
        time.sleep(0.001)
    twice.send_signal(signal.SIGTERM)
    assert twice.wait(60) == -signal.SIGTERM


def test_critic_warmup_holds_the_actors_still_then_lets_them_learn(tmp_path):
    algo = dataclasses.replace(tiny(tmp_path).algo, critic_warmup=2)
    trainer = Trainer(tiny(tmp_path, algo=algo, run_name="warm"))
    start = _params(trainer)
    for _ in range(2):
        trainer.collect()
        trainer.learn()
    warm = _params(trainer)
    for name, value in warm.items():
        if ".actor.net." in f".{name}" or name.endswith("log_std"):
            assert torch.equal(value, start[name]), name  # the actors did not move
    critic = [k for k in warm if ".critic.net." in f".{k}"]
    assert any(not torch.equal(warm[k], start[k]) for k in critic)  # the critics learned
    assert trainer.algorithm.updates == 2
    trainer.collect()
    trainer.learn()
    moved = _params(trainer)
    actor = [k for k in moved if ".actor.net." in f".{k}"]
    assert any(not torch.equal(moved[k], warm[k]) for k in actor)  # after the warm-up they learn
    assert trainer.algorithm.state_dict()["updates"] == 3


def test_one_agent_on_both_arms_warm_starts_from_a_pair_acting_as_it(tmp_path):
    source = Trainer(tiny(tmp_path, iterations=1, run_name="pair", seed=1))
    source.train()
    ckpt = tmp_path / "pair" / "checkpoint.pt"
    joint = dataclasses.replace(tiny(tmp_path).algo, algo="ppo", hidden=(64, 64))
    warm = Trainer(tiny(tmp_path, iterations=0, run_name="joint", init_from=ckpt, algo=joint))
    pair = source.algorithm.agents
    (agent,) = warm.algorithm.agents.values()
    torch.manual_seed(0)
    obs = {a: torch.randn(16, pair[a].actor.obs_norm.mean.numel()) for a in ("thrower", "catcher")}
    with torch.no_grad():
        want = torch.cat([pair[a].actor(obs[a]) for a in ("thrower", "catcher")], dim=1)
        got = agent.actor(torch.cat([obs["thrower"], obs["catcher"]], dim=1))
    assert got.shape == (16, 26) and torch.allclose(got, want, atol=1e-5)
    # Its critic is its own (the pair's see another input), as the profile initialises it.
    fresh = Trainer(tiny(tmp_path, iterations=0, run_name="fresh", algo=joint))
    (own,) = fresh.algorithm.agents.values()
    assert torch.equal(agent.critic.net[0].weight, own.critic.net[0].weight)
    with pytest.raises(ValueError, match=r"init_from: its agent's actor.net.0.weight is \(64, "):
        narrow = dataclasses.replace(joint, hidden=(48, 48))
        Trainer(tiny(tmp_path, iterations=0, run_name="narrow", init_from=ckpt, algo=narrow))


def test_warm_start_anchor_holds_the_start_and_its_normalisers_stay_frozen(tmp_path):
    source = Trainer(tiny(tmp_path, iterations=2, run_name="source", seed=1))
    source.train()
    ckpt = tmp_path / "source" / "checkpoint.pt"
    algo = dataclasses.replace(tiny(tmp_path).algo, anchor_coef=0.5, anchor_decay=4, critic_warmup=1)
    warm = Trainer(tiny(tmp_path, run_name="anchored", seed=2, init_from=ckpt, algo=algo))
    loaded = {
        a: {k: v.clone() for k, v in ag.actor.state_dict().items()} for a, ag in warm.algorithm.agents.items()
    }
    for a, anchor in warm.algorithm.anchors.items():
        for k, v in anchor.state_dict().items():
            assert torch.equal(v, source.algorithm.agents[a].actor.state_dict()[k]), (a, k)
    metrics = {}
    for _ in range(3):
        warm.collect()
        metrics = warm.learn()
    for a, ag in warm.algorithm.agents.items():
        for k in ("mean", "var", "count"):  # the actors' inputs are the ones they were trained on
            assert torch.equal(getattr(ag.actor.obs_norm, k), loaded[a][f"obs_norm.{k}"]), (a, k)
        assert not torch.equal(ag.actor.net[0].weight, loaded[a]["net.0.weight"])  # the actor learned
        assert 0.0 < metrics[f"losses/{a}/kl_anchor"] < 1.0
    # The weight falls linearly over 4 updates after the 1-update warm-up: the first actor update
    # (the 2nd) has all of it, the 3rd 0.5 * (1 - 1/4), the 4th will have 0.5 * (1 - 2/4).
    assert metrics["policy/anchor_coef"] == pytest.approx(0.375)
    assert warm.algorithm.anchor_weight() == pytest.approx(0.25)
    # Without the freeze the normalisers fold in each rollout, as a fresh actor's do.
    algo = dataclasses.replace(algo, freeze_warm_norm=False, anchor_coef=0.0)
    thawed = Trainer(tiny(tmp_path, run_name="thawed", seed=2, init_from=ckpt, algo=algo))
    before = float(thawed.algorithm.agents["catcher"].actor.obs_norm.count)
    thawed.collect()
    thawed.learn()
    assert float(thawed.algorithm.agents["catcher"].actor.obs_norm.count) == pytest.approx(before + 16 * 8)
    assert thawed.algorithm.anchors == {}


def _warm_run_resumes_exactly(tmp_path, **algo_changes):
    """A warm-started run of 3 iterations, and the same killed after 2 and resumed: both trainers,
    their networks checked equal."""
    source = Trainer(tiny(tmp_path, iterations=1, run_name="source", seed=1))
    source.train()
    ckpt = tmp_path / "source" / "checkpoint.pt"
    algo = dataclasses.replace(tiny(tmp_path).algo, **algo_changes)
    full = Trainer(tiny(tmp_path, iterations=3, run_name="full", init_from=ckpt, algo=algo))
    full.train()
    Trainer(tiny(tmp_path, iterations=2, run_name="killed", init_from=ckpt, algo=algo)).train()
    resumed = Trainer(tiny(tmp_path, iterations=3, init_from=ckpt, algo=algo, resume=tmp_path / "killed"))
    resumed.train()
    a, b = _params(full), _params(resumed)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    return full, resumed


def test_a_trust_region_run_resumes_with_its_actor_rate(tmp_path):
    # A warm start at sigma 0.01 and a rate of 1e-2: the actors' steps leave a trust region of 1e-3
    # and their rates fall (the critics' stay); a killed run resumes with those rates exactly.
    full, resumed = _warm_run_resumes_exactly(tmp_path, desired_kl=1e-3, lr=1e-2, warm_start_std=0.01)
    for name, agent in full.algorithm.agents.items():
        actor, critic = agent.optimizer.param_groups
        assert actor["lr"] < 1e-2 and critic["lr"] == 1e-2
        assert resumed.algorithm.agents[name].optimizer.param_groups[0]["lr"] == actor["lr"]
    rows = list(csv.DictReader((tmp_path / "full" / "progress.csv").open()))
    assert float(rows[-1]["losses/thrower/actor_lr"]) < 1e-2


def test_anchored_warm_start_resumes_exactly(tmp_path):
    full, resumed = _warm_run_resumes_exactly(tmp_path, anchor_coef=0.3)
    assert resumed.algorithm.frozen_norm == {"thrower", "catcher"}
    for name, anchor in resumed.algorithm.anchors.items():
        for k, v in anchor.state_dict().items():
            assert torch.equal(v, full.algorithm.anchors[name].state_dict()[k]), (name, k)
