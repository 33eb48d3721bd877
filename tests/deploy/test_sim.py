"""`dydex deploy sim`: faults injected into the loop never produce a command outside the limits,
bad inputs hold the pose; the RGB path renders and runs; the command runs from the CLI."""

from __future__ import annotations

import json

import pytest

from dydex.deploy.faults import FAULTS
from dydex.deploy.sim import DeploySimConfig, binomial_z, deploy_sim


def _small(export, tmp_path, **kw) -> DeploySimConfig:
    base = dict(
        export=export,
        objects="cube,sphere",
        episodes=2,
        envs_per_object=2,
        seed=1,
        out=tmp_path,
        progress=False,
    )
    return DeploySimConfig(**(base | kw))


def test_faults_keep_every_command_inside_the_limits_and_hold_on_bad_inputs(exports, tmp_path):
    result = deploy_sim(_small(exports["geometric"], tmp_path, faults=("none", *FAULTS)))
    scenarios = result["scenarios"]
    for name, s in scenarios.items():
        assert s["episodes"] == 4, name
        assert s["limit_violations"] == 0, name
    injected = {k: s["injected_steps"] for k, s in scenarios.items()}
    assert injected["none"] == 0 and injected["heavy_object"] == 0
    assert all(injected[k] > 0 for k in ("drop_frames", "freeze_frame", "latency_spike", "nan_joint"))
    nan = scenarios["nan_joint"]
    # Every NaN reading was caught and held (one step per episode that lived past start_s).
    assert nan["interventions"]["nonfinite_input"] == nan["injected_steps"]
    assert nan["held_steps"] >= nan["injected_steps"]
    # A frame frozen for 100 ms turns stale after 50 ms: about 3 held steps per episode.
    freeze = scenarios["freeze_frame"]
    assert freeze["interventions"]["stale_input"] > 0 and freeze["held_steps"] > 0
    for quiet in ("none", "latency_spike", "heavy_object"):  # 33 ms old packets are still fresh
        s = scenarios[quiet]["interventions"]
        assert s["nonfinite_input"] == s["stale_input"] == s["watchdog"] == 0, quiet
    written = json.loads((tmp_path / "deploy.json").read_text())
    assert set(written["scenarios"]) == {"none", *FAULTS}
    assert "| nan_joint |" in (tmp_path / "deploy.md").read_text()


def test_the_rgb_export_drives_the_rendered_robot(exports, tmp_path):
    result = deploy_sim(_small(exports["rgb"], tmp_path, objects="cube", episodes=1, envs_per_object=1))
    s = result["scenarios"]["none"]
    assert s["episodes"] == 1 and s["steps"] >= 1 and s["limit_violations"] == 0
    assert s["interventions"]["watchdog"] == 0 and s["held_steps"] == 0


def test_binomial_z():
    assert binomial_z(0.5, 100, 0.5, 100) == 0.0
    assert binomial_z(0.6, 100, 0.4, 100) == pytest.approx(2.8284, abs=1e-3)


def test_cli_runs_deploy_sim_and_refuses_bad_input(exports, tmp_path, capsys):
    from dydex.cli import main

    main(
        [
            "deploy",
            "sim",
            "--export",
            str(exports["geometric"]),
            "--objects",
            "cube",
            "--episodes",
            "1",
            "--envs-per-object",
            "1",
            "--no-progress",
            "--out",
            str(tmp_path),
        ]
    )
    assert "| none | 1 |" in capsys.readouterr().out
    with pytest.raises(SystemExit) as stop:
        main(["deploy", "sim", "--export", str(tmp_path / "missing")])
    assert stop.value.code == 2
    assert "no manifest.json" in capsys.readouterr().err
    main(["deploy", "check", "--export", str(exports["rgb"])])
    assert "hashes match" in capsys.readouterr().out
