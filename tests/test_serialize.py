"""The config serialiser and the run files: round trips, old configs, atomic saves, history."""

import csv
import json
from pathlib import Path

import pytest
import torch

from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.rl.config import MAPPOConfig, TrainConfig
from dydex.runs import RunLogger, atomic_save, save_checkpoint
from dydex.serialize import dumps, from_jsonable, to_jsonable, write_json


def test_train_config_round_trips_through_json():
    cfg = TrainConfig(
        env=EnvConfig(
            num_envs=3,
            history=4,
            target_low=(0.4, 0.1, 1.2),
            randomization=RandomizationConfig(enabled=False),
        ),
        algo=MAPPOConfig(hidden=(8, 8), agent_hidden={"thrower": (4, 2)}),
        log_dir=Path("somewhere"),
        init_agents=("thrower",),
    )
    data = json.loads(dumps(cfg))
    assert data["env"]["target_low"] == [0.4, 0.1, 1.2] and data["log_dir"] == "somewhere"
    back = from_jsonable(TrainConfig, data)
    assert back == cfg
    assert isinstance(back.env.target_low, tuple) and isinstance(back.log_dir, Path)
    assert back.algo.agent_hidden == {"thrower": (4, 2)} and back.algo.hidden_of("catcher") == (8, 8)


def test_unknown_fields_are_refused_or_dropped():
    data = to_jsonable(EnvConfig()) | {"gone": 1}
    data["reward"] = data["reward"] | {"old_term": 2.0}
    with pytest.raises(ValueError, match=r"\['gone'\] are not EnvConfig fields"):
        from_jsonable(EnvConfig, data)
    assert from_jsonable(EnvConfig, data, strict=False) == EnvConfig()
    # Fields missing from older files keep their defaults.
    assert from_jsonable(EnvConfig, {"history": 8}).sim_backend == "mujoco"


def test_write_json_is_atomic_and_readable(tmp_path):
    path = write_json(tmp_path / "config.json", {"cfg": EnvConfig(num_envs=2)})
    assert json.loads(path.read_text())["cfg"]["num_envs"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_checkpoint_history_every_n(tmp_path):
    for step in range(1, 7):
        save_checkpoint({"step": step}, tmp_path, step, keep_every=2)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["checkpoint.pt", "checkpoint_2.pt", "checkpoint_4.pt", "checkpoint_6.pt"]
    assert torch.load(tmp_path / "checkpoint_4.pt")["step"] == 4
    assert torch.load(tmp_path / "checkpoint.pt")["step"] == 6
    atomic_save({"x": 1}, tmp_path / "other.pt")
    assert not list(tmp_path.glob("*.tmp"))


def test_run_logger_drops_rows_past_the_resumed_step(tmp_path):
    log = RunLogger(tmp_path, step_key="round", tensorboard=False)
    for k in range(1, 5):
        log.log(k, {"loss": 1.0 / k})
    log.close()
    log = RunLogger(tmp_path, step_key="round", tensorboard=False, keep_until=2)
    log.log(3, {"loss": 0.0, "new_key": 1.0})
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    assert [(r["round"], r["loss"]) for r in rows] == [("1", "1.0"), ("2", "0.5"), ("3", "0.0")]
    assert list(rows[0]) == ["round", "loss"]
