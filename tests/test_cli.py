"""The `dydex` command: every subcommand listed, training profiles selectable, resume from the run's
own config, `demos info FILE`, errors as one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dydex import cli
from dydex.demos.dataset import LOW_DIM, DemoWriter
from dydex.rl.config import TrainConfig

TINY = [
    "--env.num-envs", "4", "--env.objects", "cube", "--env.num-threads", "1",
    "--env.randomization.no-enabled", "--algo.hidden", "16", "16", "--algo.epochs", "1",
    "--algo.minibatch-size", "32", "--algo.rollout-steps", "8", "--algo.lambda-reg", "0",
    "--torch-threads", "1",
]  # fmt: skip


@pytest.fixture
def captured(monkeypatch):
    """The TrainConfig `dydex train ...` would train with, instead of training."""
    seen: list[TrainConfig] = []
    monkeypatch.setattr("dydex.rl.trainer.train", lambda cfg: seen.append(cfg) or "trained")
    return seen


def test_help_lists_train_beside_the_other_subcommands(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for name in ("train", "eval", "demo", "demos", "view", "bc", "vision", "plot"):
        assert f"• {name} " in out, name
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    out = capsys.readouterr().out
    assert "• cpu" in out and "• paper" in out and "--resume" in out


def test_profiles_are_subcommands_with_their_own_defaults(captured):
    cli.main(["train", "paper", "--iterations", "3"])
    cli.main(["train", "cpu", "--env.num-envs", "8"])
    cli.main(["train", "--profile", "cpu"])  # the older form still selects the profile
    paper, cpu, older = captured
    assert (paper.profile, paper.env.num_envs, paper.algo.hidden, paper.iterations) == (
        "paper",
        512,
        (512, 512, 512),
        3,
    )
    assert (cpu.profile, cpu.env.num_envs, cpu.algo.hidden, cpu.iterations) == (
        "cpu",
        8,
        (256, 256, 128),
        20000,
    )
    assert older == TrainConfig(**{**cpu.__dict__, "env": older.env}) and older.env.num_envs == 64


def _tiny_run(tmp_path) -> tuple[TrainConfig, object]:
    cli.main(["train", "cpu", *TINY, "--iterations", "2", "--log-dir", str(tmp_path), "--run-name", "r"])
    return tmp_path / "r"


def test_bare_resume_restores_the_runs_own_config(tmp_path, monkeypatch):
    run = _tiny_run(tmp_path)
    seen: list[TrainConfig] = []
    monkeypatch.setattr("dydex.rl.trainer.train", lambda cfg: seen.append(cfg) or "trained")
    cli.main(["train", "--resume", str(run)])
    cli.main(["train", "--resume", str(run), "--iterations", "5"])
    bare, longer = seen
    own = json.loads((run / "config.json").read_text())
    assert bare.iterations == own["iterations"] == 2  # not the cpu profile's 20000
    assert bare.env.num_envs == 4 and bare.algo.hidden == (16, 16) and bare.algo.lambda_reg == 0.0
    assert bare.profile == "cpu" and bare.resume == run
    assert longer.iterations == 5 and longer.env == bare.env and longer.algo == bare.algo


def test_resume_records_budget_changes_and_refuses_others(tmp_path, capsys):
    run = _tiny_run(tmp_path)
    cli.main(["train", "--resume", str(run), "--iterations", "3"])
    saved = json.loads((run / "config.json").read_text())
    assert saved["iterations"] == 3
    assert saved["resumed"] == [{"changes": {"iterations": [2, 3]}}]
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        cli.main(["train", "--resume", str(run), "--env.num-envs", "8"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "env.num_envs (4 -> 8)" in err and "Only iterations, time_budget_s" in err
    with pytest.raises(SystemExit):
        cli.main(["train", "cpu", "--resume", str(run)])
    assert "leave out the profile 'cpu'" in capsys.readouterr().err


def test_demos_info_takes_the_file_as_its_argument(tmp_path, capsys):
    path = tmp_path / "d.h5"
    rng = np.random.default_rng(0)
    with DemoWriter.create(path, {}, image_size=None) as writer:
        buf = writer.new_episode()
        for _ in range(3):
            buf.add_frame({k: rng.uniform(-1, 1, w) for k, w in LOW_DIM.items()})
        writer.save_episode(buf, object="cube", source="scripted", seed=0, outcome="caught")
    cli.main(["demos", "info", str(path)])
    out = capsys.readouterr().out
    assert out.startswith(f"{path}: schema dydex-demos v1, 1 episodes, 3 steps")


def test_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    bad = ["eval", "--objects", str(tmp_path / "nope.yaml")]
    with pytest.raises(SystemExit):
        cli.main(bad)
    assert "Traceback" not in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["--debug", *bad])
    assert "Traceback (most recent call last)" in capsys.readouterr().err
    monkeypatch.setenv("DYDEX_DEBUG", "1")
    with pytest.raises(SystemExit):
        cli.main(bad)
    assert "Traceback (most recent call last)" in capsys.readouterr().err
