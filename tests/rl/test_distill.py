"""DAgger distillation: labels from the privileged teacher, aggregation, resume, a loadable student."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from dydex.envs.handover import AGENTS
from dydex.eval.evaluate import load_agents, run_config
from dydex.rl.distill import DistillConfig, Distiller, distill

TEACHER = Path(__file__).parents[2] / "checkpoints" / "mappo_cpu_geometric"


def _cfg(out: Path, rounds: int) -> DistillConfig:
    # The "none" source (f = 0) stands in for the rendered one: same code path, no rendering.
    return DistillConfig(
        teacher=TEACHER,
        out=out,
        feature_source="none",
        objects="cube,sphere",
        num_envs=4,
        rounds=rounds,
        steps_per_round=10,
        epochs=2,
        minibatch_size=16,
    )


def test_labels_are_the_teachers_clipped_actions_on_privileged_observations(tmp_path):
    d = Distiller(_cfg(tmp_path, 1))
    env = d.env
    privileged = env.privileged_observations()
    d.collect(beta=1.0)
    first = {a: d.data[f"{a}_label"][0] for a in AGENTS}
    for a in AGENTS:
        with torch.no_grad():
            expected = d.teacher[a].actor(torch.as_tensor(privileged[a], dtype=torch.float32)).clamp(-1, 1)
        np.testing.assert_allclose(first[a], expected.numpy(), rtol=1e-6)
        assert len(d.data[f"{a}_obs"]) == 10  # one entry per control step
        assert np.abs(np.concatenate(d.data[f"{a}_label"])).max() <= 1.0


def test_fitting_lowers_the_imitation_error(tmp_path):
    d = Distiller(_cfg(tmp_path, 1))
    d.collect(beta=1.0)
    obs = torch.as_tensor(np.concatenate(d.data["catcher_obs"]))
    label = torch.as_tensor(np.concatenate(d.data["catcher_label"]))
    actor = d.student["catcher"].actor
    d.round = 1  # keep the normaliser: compare the same network before and after
    with torch.no_grad():
        before = torch.mean((actor(obs) - label) ** 2).item()
    d.cfg.epochs = 30
    losses = d.fit()
    assert losses["catcher_mse_final"] < before


def test_run_writes_a_loadable_student_and_resumes(tmp_path):
    out = tmp_path / "student"
    distill(_cfg(out, 2))
    rows = list(csv.DictReader((out / "progress.csv").open()))
    assert [int(r["round"]) for r in rows] == [1, 2]
    assert [float(r["beta"]) for r in rows] == [1.0, 0.5]
    assert [int(r["samples"]) for r in rows] == [40, 80]  # 4 envs x 10 steps per round, aggregated
    config = run_config(out)
    assert config["env"]["feature_source"] == "none" and config["distill"]["rounds"] == 2
    # Continue to round 3: the dataset is kept, the log appended.
    distill(_cfg(out, 3))
    rows = list(csv.DictReader((out / "progress.csv").open()))
    assert [int(r["round"]) for r in rows] == [1, 2, 3]
    assert int(rows[-1]["samples"]) == 120
    # The student is a training checkpoint that the evaluator loads.
    d = Distiller(_cfg(tmp_path / "probe", 1))
    agents, algo = load_agents(out, d.env)
    assert algo == "mappo" and set(agents) == set(AGENTS)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="DistillConfig.rounds must be >= 1"):
        DistillConfig(rounds=0)
    with pytest.raises(ValueError, match=r"DistillConfig.beta_decay must be in \[0, 1\]"):
        DistillConfig(beta_decay=2.0)
    with pytest.raises(ValueError, match="DistillConfig.lr and lr_final must satisfy 0 < lr_final <= lr"):
        DistillConfig(lr=1e-4, lr_final=1e-3)
    with pytest.raises(ValueError, match=r"DistillConfig.action_filter must be two weights .* in \(0, 1\]"):
        DistillConfig(action_filter=(0.0, 0.5))


def test_student_env_is_the_teachers_with_the_students_features(tmp_path):
    import json
    import shutil

    teacher = tmp_path / "teacher"
    teacher.mkdir()
    shutil.copy(TEACHER / "checkpoint.pt", teacher / "checkpoint.pt")
    config = json.loads((TEACHER / "config.json").read_text())
    config["env"] |= {"action_filter": [1.0, 0.3], "catch_start_prob": 0.5, "target_low": [0.4, 0.15, 1.22]}
    (teacher / "config.json").write_text(json.dumps(config))
    cfg = _cfg(tmp_path / "student", 1)
    env = Distiller(DistillConfig(**{**cfg.__dict__, "teacher": teacher})).env.cfg
    assert (env.action_filter, env.catch_start_prob, env.target_low) == ((1.0, 0.3), 0.0, (0.4, 0.15, 1.22))
    assert (env.feature_source, env.num_envs, env.objects) == ("none", 4, "cube,sphere")


def test_an_action_filter_replaces_the_teachers_in_the_students_env_and_config(tmp_path):
    cfg = _cfg(tmp_path / "student", 1)
    teacher_filter = Distiller(cfg).env.cfg.action_filter
    filtered = {**cfg.__dict__, "out": tmp_path / "filtered", "action_filter": (0.4, 0.6)}
    d = Distiller(DistillConfig(**filtered))
    assert teacher_filter != (0.4, 0.6)
    assert d.env.cfg.action_filter == (0.4, 0.6)
    assert tuple(d.config["env"]["action_filter"]) == (0.4, 0.6)
    # The checkpoint may name another filter to act under: the env of the distillation is unchanged.
    acting = {**filtered, "out": tmp_path / "acting", "checkpoint_action_filter": (0.4, 0.3)}
    d = Distiller(DistillConfig(**acting))
    assert d.env.cfg.action_filter == (0.4, 0.6)
    assert tuple(d.config["env"]["action_filter"]) == (0.4, 0.3)
    with pytest.raises(ValueError, match=r"DistillConfig.checkpoint_action_filter must be two weights"):
        DistillConfig(checkpoint_action_filter=(0.5, 1.5))


def test_round_schedule_falls_from_lr_to_lr_final_along_a_cosine_and_restarts():
    from dydex.rl.distill import round_schedule

    optimizer = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=0.5)
    for _ in range(2):  # every round starts again at lr
        schedule = round_schedule(optimizer, 1e-3, 1e-4, 5)
        seen = []
        for _ in range(5):
            seen.append(optimizer.param_groups[0]["lr"])
            optimizer.step()
            schedule.step()
        # Hand-worked: 1e-4 + 0.9e-3 (1 + cos(pi k / 4)) / 2, k = 0..4.
        expect = [1e-4 + 0.9e-3 * (1 + np.cos(np.pi * k / 4)) / 2 for k in range(5)]
        np.testing.assert_allclose(seen, expect, rtol=1e-9)


def _narrower_student(tmp_path):
    """The committed geometric pair's first member (`dydex split`): its thrower, its catcher one of
    the six catcher members (a sixth of the merge's width), with the geometric pair's observations."""
    from dydex.policies.ensemble import SplitConfig, split

    return split(SplitConfig(checkpoint=TEACHER, out=tmp_path / "split"))[0]


def _other_teacher(tmp_path):
    """A second teacher of the same observations: the geometric pair with both agents' arm commands
    halved about 0 (`dydex scale`)."""
    from dydex.policies.scaling import ScaleConfig, scale

    half = scale(ScaleConfig(checkpoint=TEACHER, agent="thrower", scale=0.5, out=tmp_path / "half_thrower"))
    return scale(ScaleConfig(checkpoint=half, agent="catcher", scale=0.5, out=tmp_path / "half"))


def test_an_ensemble_of_teachers_labels_with_the_mean_of_their_actions(tmp_path):
    other = _other_teacher(tmp_path)  # the same observations
    cfg = _cfg(tmp_path, 1)
    d = Distiller(DistillConfig(**{**cfg.__dict__, "teacher_ensemble": (other,)}))
    privileged = d.env.privileged_observations()
    labels = d.labels()
    second, _ = load_agents(other, d.env)
    for a in AGENTS:
        obs = torch.as_tensor(privileged[a], dtype=torch.float32)
        with torch.no_grad():
            one, two = (t[a].actor(obs).clamp(-1, 1).numpy() for t in (d.teacher, second))
        np.testing.assert_allclose(labels[a], (one + two) / 2, rtol=1e-6, atol=1e-7)
        assert np.abs(one - two)[:, :7].max() > 1e-4  # two different teachers: the arms' commands differ


def test_an_ensemble_teacher_with_other_observations_is_refused(tmp_path):
    from dydex.demos.scripted import ScriptedThrowerConfig
    from dydex.experts.distill import ExpertDistillConfig, distill_experts

    run = distill_experts(
        ExpertDistillConfig(
            out=tmp_path / "h1", objects="cube", num_envs=1, rounds=1, steps_per_round=4, epochs=1,
            minibatch_size=4, thrower_history=1, thrower=ScriptedThrowerConfig(rehearsals=1),
        )
    )  # fmt: skip
    cfg = _cfg(tmp_path / "student", 1)
    with pytest.raises(ValueError, match="DistillConfig.teacher_ensemble: .* observes"):
        Distiller(DistillConfig(**{**cfg.__dict__, "teacher_ensemble": (run,)}))


def test_a_student_init_starts_the_student_with_its_own_widths_and_normalisers(tmp_path):
    import json
    import shutil

    member = _narrower_student(tmp_path)  # narrower than its teacher
    start, rgb = tmp_path / "start", tmp_path / "rgb"
    config = json.loads((member / "config.json").read_text())
    for run, source in ((start, "none"), (rgb, "rgb")):  # the tests' student env; another source
        run.mkdir()
        shutil.copy(member / "checkpoint.pt", run / "checkpoint.pt")
        (run / "config.json").write_text(
            json.dumps(config | {"env": config["env"] | {"feature_source": source}})
        )
    config["env"]["feature_source"] = "none"
    cfg = _cfg(tmp_path / "student", 1)
    d = Distiller(DistillConfig(**{**cfg.__dict__, "student_init": start}))
    first, _ = load_agents(start, d.env)
    teacher_width = d.teacher["catcher"].actor.net[0].out_features
    own_width = config["algo"].get("agent_hidden", {}).get("catcher", config["algo"]["hidden"])[0]
    assert d.student["catcher"].actor.net[0].out_features == own_width != teacher_width
    assert d.config["algo"]["hidden"] == tuple(config["algo"]["hidden"])
    for a in AGENTS:
        for (name, mine), theirs in zip(
            d.student[a].state_dict().items(), first[a].state_dict().values(), strict=True
        ):
            assert torch.equal(mine, theirs), name
    norm = d.student["catcher"].actor.obs_norm.mean.clone()
    d.run()
    assert torch.equal(d.student["catcher"].actor.obs_norm.mean, norm)  # kept, not refitted
    assert run_config(cfg.out)["algo"]["hidden"] == config["algo"]["hidden"]
    # One that observes another feature source is refused, naming the field.
    with pytest.raises(ValueError, match=r"DistillConfig.student_init: .* observes \('rgb'"):
        Distiller(DistillConfig(**{**cfg.__dict__, "out": tmp_path / "other", "student_init": rgb}))
    with pytest.raises(ValueError, match="DistillConfig.student_init: no such checkpoint"):
        DistillConfig(student_init=tmp_path / "missing")


def test_imitation_loss_weighs_each_samples_squared_error():
    from dydex.rl.distill import imitation_loss

    pred = torch.tensor([[1.0, 3.0], [0.0, 0.0]])
    label = torch.tensor([[0.0, 1.0], [0.0, 2.0]])
    # per-sample mean squared errors: (1 + 4) / 2 = 2.5 and (0 + 4) / 2 = 2
    assert imitation_loss(pred, label).item() == pytest.approx(2.25)
    assert imitation_loss(pred, label, torch.tensor([3.0, 1.0])).item() == pytest.approx((3 * 2.5 + 2) / 4)
    assert imitation_loss(pred, label, torch.ones(2)).item() == pytest.approx(2.25)
