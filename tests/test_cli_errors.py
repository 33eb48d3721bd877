"""Bad input meets one line on stderr and exit status 2, never a traceback: the 15 cases a new user
ran into (object files, object names, checkpoints, demonstration files, resuming a run), and
training the regularised method without pi*."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from dydex import cli
from dydex.demos.dataset import LOW_DIM, DemoWriter
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.rl.config import MAPPOConfig, TrainConfig
from dydex.serialize import to_jsonable


def _objects(path: Path, *entries: dict) -> str:
    path.write_text(yaml.safe_dump({"objects": list(entries)}))
    return str(path)


def _run_dir(path: Path, checkpoint: bytes) -> str:
    """A run directory with a tiny run's config.json and the given bytes as its checkpoint.pt."""
    path.mkdir()
    cfg = TrainConfig(
        env=EnvConfig(
            num_envs=2, objects="cube", num_threads=1, randomization=RandomizationConfig(enabled=False)
        ),
        algo=MAPPOConfig(hidden=(8,), lambda_reg=0.0),
        iterations=1,
    )
    (path / "config.json").write_text(json.dumps(to_jsonable(cfg)))
    (path / "checkpoint.pt").write_bytes(checkpoint)
    return str(path)


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> dict[str, tuple[list[str], str]]:
    """Each case: the command line and a fragment its one-line message must hold."""
    d = tmp_path_factory.mktemp("bad")
    rng = np.random.default_rng(0)
    (d / "garbage.stl").write_bytes(rng.integers(0, 256, 300, dtype=np.uint8).tobytes())
    real = Path(__file__).parents[1] / "checkpoints" / "mappo_cpu_geometric" / "checkpoint.pt"
    demos = d / "demos.h5"
    with DemoWriter.create(demos, {}, image_size=None) as writer:
        for seed in range(3):
            buf = writer.new_episode()
            for _ in range(50):
                buf.add_frame({k: rng.uniform(-1, 1, w) for k, w in LOW_DIM.items()})
            writer.save_episode(buf, object="cube", source="scripted", seed=seed, outcome="caught")
    (d / "truncated.h5").write_bytes(demos.read_bytes()[: demos.stat().st_size // 2])
    box = {"name": "my_box", "shape": "box", "size": [0.05, 0.05, 0.05], "mass": 0.1}
    run = _run_dir(d / "run", real.read_bytes()[:1000])
    (d / "broken.yaml").write_text("objects: [\n")
    return {
        "negative mass": (
            ["view", "--object", _objects(d / "neg.yaml", box | {"mass": -0.1}), "--out", str(d / "v.png")],
            "mass must be > 0 kg, got -0.1",
        ),
        "missing mesh": (
            ["view", "--object", _objects(d / "mesh.yaml", {**box, "shape": "mesh", "mesh_file": "no.stl"})],
            "mesh_file not found",
        ),
        "garbage mesh": (
            [
                "view",
                "--object",
                _objects(d / "garbage.yaml", {**box, "shape": "mesh", "mesh_file": "garbage.stl"}),
            ],
            "mesh_file could not be read",
        ),
        "unparsable object file": (["view", "--object", str(d / "broken.yaml")], "could not be parsed"),
        "unknown object name": (
            ["view", "--object", "pyramid"],
            "unknown object name 'pyramid'; known names: cone",
        ),
        "wrong --objects path": (["eval", "--objects", str(d / "nope.yaml")], "object file not found"),
        "2 m sphere": (
            ["eval", "--objects", _objects(d / "big.yaml", {**box, "shape": "sphere", "size": [2.0]})],
            "too large for the hands: bounding radius 2 m, allowed up to 0.25 m",
        ),
        "user object named cube": (
            ["eval", "--objects", _objects(d / "cube.yaml", box | {"name": "cube"})],
            "name 'cube' is a catalogue object's",
        ),
        "no checkpoint there": (["eval", "--checkpoint", str(d / "none")], "no checkpoint file at"),
        "truncated checkpoint": (
            ["eval", "--checkpoint", run, "--objects", "cube", "--episodes", "1"],
            f"{run}/checkpoint.pt is not a readable torch checkpoint",
        ),
        "random-bytes checkpoint": (
            ["eval", "--checkpoint", _run_dir(d / "random", rng.bytes(4096)), "--objects", "cube"],
            "random/checkpoint.pt is not a readable torch checkpoint (truncated, or not written by dydex): ",
        ),
        "truncated demonstrations": (
            ["demos", "info", str(d / "truncated.h5")],
            "truncated.h5 is not a readable",
        ),
        "resume of no run": (["train", "--resume", str(d / "none")], "no config.json in"),
        "resume of a damaged checkpoint": (
            ["train", "--resume", _run_dir(d / "damaged", b"\x80\x02garbage")],
            "TrainConfig.resume: checkpoint",
        ),
        "resume with other settings": (
            ["train", "--resume", run, "--algo.lr", "0.1"],
            "algo.lr (0.0001 -> 0.1)",
        ),
        "human regularisation without pi*": (
            [
                "train",
                "cpu",
                "--algo.human-policy",
                "None",
                "--env.num-envs",
                "2",
                "--env.objects",
                "cube",
                "--log-dir",
                str(d / "runs"),
            ],
            "no pi* is given: pass --algo.human-policy PATH",
        ),  # fmt: skip
    }


CASES = [
    "negative mass",
    "missing mesh",
    "garbage mesh",
    "unparsable object file",
    "unknown object name",
    "wrong --objects path",
    "2 m sphere",
    "user object named cube",
    "no checkpoint there",
    "truncated checkpoint",
    "random-bytes checkpoint",
    "truncated demonstrations",
    "resume of no run",
    "resume of a damaged checkpoint",
    "resume with other settings",
    "human regularisation without pi*",
]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_line_and_exit_2(bad, case, capsys, monkeypatch):
    monkeypatch.delenv("DYDEX_DEBUG", raising=False)
    argv, fragment = bad[case]
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"dydex {argv[0]}") and ": error: " in lines[0]
    assert fragment in lines[0], lines[0]
    assert "charset_normalizer" not in lines[0]


def test_every_case_is_checked(bad):
    assert sorted(bad) == sorted(CASES) and len(CASES) == 16


def test_a_negative_seed_is_refused_while_parsing(capsys):
    # A value refused by a config's own validation: tyro's parse-error box, naming the field.
    for argv, message in (
        (["eval", "--seed", "-1"], "EvalConfig.seed must be >= 0, got -1"),
        (["train", "cpu", "--seed", "-1"], "TrainConfig.seed must be >= 0, got -1"),
        (["demo", "--seed", "-1"], "DemoConfig.seed must be >= 0, got -1"),
    ):
        with pytest.raises(SystemExit) as exit_:
            cli.main(argv)
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and "Traceback" not in err
        assert message in " ".join(err.replace("│", " ").split())
