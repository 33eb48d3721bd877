"""`dydex eval`: determinism, the table writers read back, user object files, videos, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from dydex.assets.objects import ObjectSpec, save_object_file
from dydex.envs.handover import FAILURES
from dydex.eval.evaluate import EvalConfig, evaluate
from dydex.eval.report import markdown, read_csv, read_markdown, to_csv

CHECKPOINT = Path(__file__).parents[2] / "checkpoints" / "mappo_cpu_geometric"


def _small(tmp_path: Path, **kw) -> EvalConfig:
    base = dict(
        checkpoint=CHECKPOINT,
        objects="cube,sphere",
        episodes=2,
        envs_per_object=2,
        seed=3,
        out=tmp_path,
        progress=False,
    )
    return EvalConfig(**(base | kw))


def test_same_seed_same_table_and_files_read_back(tmp_path):
    a = evaluate(_small(tmp_path / "a"))
    b = evaluate(_small(tmp_path / "b"))
    assert a["table"] == b["table"]
    table = a["table"]
    assert list(table) == ["cube", "sphere", "average"]
    for name in ("cube", "sphere"):
        assert table[name]["episodes"] == 2
        assert 0.0 <= table[name]["success_rate"] <= table[name]["hit_rate"] <= 1.0
        assert set(table[name]["failures"]) == set(FAILURES)
        for k in ("jerk_rms", "kl_human"):
            assert np.isfinite(table[name]["human"][k])
    # Every file says the same as the returned table.
    saved = json.loads((tmp_path / "a" / "eval.json").read_text())
    assert saved["table"] == json.loads(json.dumps(table))
    csv_rows = read_csv((tmp_path / "a" / "eval.csv").read_text())
    md_rows = read_markdown((tmp_path / "a" / "eval.md").read_text())
    for name in ("cube", "sphere", "average"):
        assert csv_rows[name]["hit_rate"] == pytest.approx(table[name]["hit_rate"], abs=1e-6)
        assert csv_rows[name]["success_rate"] == pytest.approx(table[name]["success_rate"], abs=1e-6)
        assert md_rows[name]["hit_rate"] == pytest.approx(table[name]["hit_rate"], abs=5e-4)
    for f in FAILURES:
        for name in ("cube", "sphere"):
            assert csv_rows[name][f] == table[name]["failures"][f]
        assert csv_rows["total"][f] == table["average"]["failures"][f]  # the json's are totals
        assert csv_rows["average"][f] == pytest.approx(table["average"]["failures"][f] / 2)


def test_another_seed_draws_other_episodes(tmp_path):
    a = evaluate(_small(tmp_path / "a", seed=0, episodes=4, envs_per_object=4))
    b = evaluate(_small(tmp_path / "b", seed=1, episodes=4, envs_per_object=4))
    human = [a["table"]["cube"]["human"]["jerk_rms"], b["table"]["cube"]["human"]["jerk_rms"]]
    assert human[0] != human[1]


def test_writers_round_trip_a_constructed_result():
    table = {
        "cube": {
            "episodes": 8,
            "hit_rate": 0.875,
            "success_rate": 0.5,
            "failures": dict.fromkeys(FAILURES, 1),
        },
        "average": {
            "episodes": 8,
            "hit_rate": 0.875,
            "success_rate": 0.5,
            "failures": dict.fromkeys(FAILURES, 1),
        },
    }
    result = {"table": table}
    md = read_markdown(markdown(result))
    assert md == {
        "cube": {"hit_rate": 0.875, "success_rate": 0.5},
        "average": {"hit_rate": 0.875, "success_rate": 0.5},
    }
    rows = read_csv(to_csv(result))
    assert rows["cube"]["episodes"] == 8 and rows["cube"]["object_fell"] == 1
    assert np.isnan(rows["cube"]["jerk_rms"])  # not measured: an empty cell


def test_failure_tables_say_total_and_the_scripted_baseline_is_shown_per_object():
    def row(hit, success, fell, episodes=4):
        failures = dict.fromkeys(FAILURES, 0) | {"object_fell": fell}
        return {"episodes": episodes, "hit_rate": hit, "success_rate": success, "failures": failures}

    table = {"cube": row(0.5, 0.25, 3), "sphere": row(1.0, 0.75, 1), "average": row(0.75, 0.5, 4, 8)}
    scripted = {"cube": row(0.25, 0.0, 2), "sphere": row(0.75, 0.5, 0), "average": row(0.5, 0.25, 2, 8)}
    md = markdown({"table": table, "scripted": scripted})
    lines = md.splitlines()
    failure_head = lines[lines.index("Episodes ending on each failure (one episode can meet several):") + 2]
    assert failure_head == "| | cube | sphere | total |"
    assert "| object_fell | 3 | 1 | 4 |" in lines
    assert "| object_fell, scripted | 2 | 0 | 2 |" in lines
    assert "| Hit rate, scripted | 25.0% | 75.0% | 50.0% |" in lines
    assert "| Success rate, scripted | 0.0% | 50.0% | 25.0% |" in lines
    rows = read_csv(to_csv({"table": table}))
    assert rows["average"]["object_fell"] == 2.0 and rows["average"]["episodes"] == 4.0  # means
    assert rows["total"]["object_fell"] == 4 and rows["total"]["episodes"] == 8  # sums
    assert np.isnan(rows["total"]["hit_rate"])


def test_episodes_not_a_multiple_of_the_envs_run_exactly_as_asked(tmp_path):
    from dydex.eval.evaluate import episode_budgets

    budgets = episode_budgets(7, 5, 2)  # 5 envs per object, objects alternate: 2, 2, 1, 1, 1 each
    assert budgets.tolist() == [2, 2, 2, 2, 1, 1, 1, 1, 1, 1]
    assert budgets[0::2].sum() == budgets[1::2].sum() == 7
    result = evaluate(_small(tmp_path, objects="cube", episodes=3, envs_per_object=2, human_policy=None))
    assert result["table"]["cube"]["episodes"] == 3 and result["episodes_per_object"] == 3


def test_objects_from_a_user_object_file(tmp_path):
    path = tmp_path / "mine.yaml"
    save_object_file([ObjectSpec(name="my_box", shape="box", size=(0.05, 0.045, 0.04), mass=0.12)], path)
    result = evaluate(_small(tmp_path / "out", objects=str(path), episodes=1, envs_per_object=1))
    assert list(result["table"]) == ["my_box", "average"]
    assert result["objects"] == str(path)


def test_scripted_baseline_measured_beside(tmp_path):
    result = evaluate(_small(tmp_path, objects="cube", episodes=1, envs_per_object=1, scripted_baseline=True))
    scripted = result["scripted"]["cube"]["human"]
    policy = result["table"]["cube"]["human"]
    assert set(scripted) == set(policy) == {"jerk_rms", "apex", "curvature", "kl_human"}
    assert scripted["jerk_rms"] != policy["jerk_rms"]
    assert "scripted" in (tmp_path / "eval.md").read_text()


def test_video_writes_readable_mp4s(tmp_path):
    result = evaluate(
        _small(tmp_path, episodes=1, envs_per_object=1, video=True, video_envs=2, video_height=96)
    )
    assert [Path(v).name for v in result["videos"]] == ["cube_env0.mp4", "sphere_env1.mp4"]  # one per object
    for path in result["videos"]:
        frames = np.asarray(iio.imread(path))
        assert frames.ndim == 4 and frames.shape[-1] == 3
        assert frames.shape[1] == 96  # the frame height asked for
    filmed = [len(f) for f in result["frames"].values()]
    assert filmed and min(filmed) >= 2  # one two-view frame per control step of the first episode


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"episodes": 0}, "EvalConfig.episodes must be >= 1"),
        ({"envs_per_object": 0}, "EvalConfig.envs_per_object must be >= 1"),
        ({"video_height": 8}, "EvalConfig.video_height must be >= 32"),
        ({"seed": -1}, "EvalConfig.seed must be >= 0"),
    ],
)
def test_bad_config_names_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        EvalConfig(**kw)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint file"):
        evaluate(_small(tmp_path, checkpoint=tmp_path / "nope"))


def test_committed_checkpoints_are_found_from_any_directory(tmp_path, monkeypatch):
    from dydex.eval.evaluate import checkpoint_file

    monkeypatch.chdir(tmp_path)
    assert checkpoint_file(Path("checkpoints/mappo_rgb")) == CHECKPOINT.parent / "mappo_rgb" / "checkpoint.pt"
    with pytest.raises(
        FileNotFoundError, match=f"looked for {tmp_path}/checkpoints/nope and .*/checkpoints/nope"
    ):
        checkpoint_file(Path("checkpoints/nope"))


def test_evaluation_never_uses_the_training_curriculum(tmp_path):
    import shutil

    from dydex.eval.evaluate import make_eval_env

    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(CHECKPOINT / "checkpoint.pt", run / "checkpoint.pt")
    config = json.loads((CHECKPOINT / "config.json").read_text())
    config["env"]["catch_start_prob"] = 0.5
    (run / "config.json").write_text(json.dumps(config))
    env, _ = make_eval_env(_small(tmp_path, checkpoint=run))
    assert env.cfg.catch_start_prob == 0.0 and not env.catch_start.any()


def test_every_outcome_knows_its_release():
    from dydex.eval.evaluate import make_eval_env, policy_rollout

    cfg = _small(Path("unused"))
    names, result = policy_rollout(cfg)
    outcomes = result.outcomes
    assert names == ["cube", "sphere"] and len(outcomes) == 4
    env, _ = make_eval_env(cfg)
    assert result.step_dt == env.step_dt > 0
    env.close()
    for o in outcomes:
        # The committed pair throws the cube and the sphere: released inside the episode.
        assert o.release is not None and 0 < o.release < o.length
    # The scripted thrower's back-swing and swing take 0.82 s: the learned one lets go about then.
    assert all(0.5 < o.release * result.step_dt < 1.5 for o in outcomes)
