"""DAgger from the privileged experts (`dydex experts distill`) and pi* by DAgger (`dydex bc dagger`):
labels, exact resume, loadable results, the thrower's state-indexed tracking."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from dydex.checkpoints import load
from dydex.demos.evaluate import make_env
from dydex.demos.scripted import ScriptedThrower, ScriptedThrowerConfig
from dydex.envs.handover import AGENTS
from dydex.eval.evaluate import load_agents
from dydex.experts.distill import ExpertDistillConfig, ExpertDistiller, distill_experts
from dydex.policies.human import (
    BCEvalConfig,
    acting_action_filter,
    eval_bc,
    load_human_policy,
    trained_action_filter,
)
from dydex.policies.human_dagger import BCDaggerConfig, HumanDagger, dagger_bc

FAST = dict(rehearsals=1)  # one rehearsal: the plain ballistic aim, fast planning
SMALL = dict(num_envs=2, steps_per_round=12, epochs=2, minibatch_size=8)


def _expert_cfg(out, rounds, **kw) -> ExpertDistillConfig:
    thrower = ScriptedThrowerConfig(**FAST)
    return ExpertDistillConfig(out=out, objects="cube,sphere", rounds=rounds, thrower=thrower, **SMALL, **kw)


def test_expert_dagger_labels_are_the_experts_clean_actions(tmp_path):
    d = ExpertDistiller(_expert_cfg(tmp_path, 1))
    d.start_round()
    labels = d.labels()
    assert set(labels) == set(AGENTS)
    np.testing.assert_array_equal(labels["thrower"], d.pair.thrower.scripted.label)
    for a in AGENTS:
        assert labels[a].shape == (2, 13) and np.abs(labels[a]).max() <= 1.0


def test_expert_dagger_resumes_exactly_and_writes_a_loadable_pair(tmp_path):
    straight = tmp_path / "straight"
    distill_experts(_expert_cfg(straight, 2))
    split = tmp_path / "split"
    distill_experts(_expert_cfg(split, 1))
    distill_experts(_expert_cfg(split, 2))  # continues after round 1
    a, b = (torch.load(p / "checkpoint.pt", weights_only=False) for p in (straight, split))
    for agent in AGENTS:
        for k, v in a["agents"][agent].items():
            torch.testing.assert_close(v, b["agents"][agent][k], rtol=0, atol=0)
    da, db = np.load(straight / "dataset.npz"), np.load(split / "dataset.npz")
    assert da["catcher_obs"].shape == (48, 64)  # 2 rounds x 12 steps x 2 envs, the catcher's 64-dim obs
    np.testing.assert_array_equal(da["catcher_label"], db["catcher_label"])
    config = json.loads((straight / "config.json").read_text())
    assert config["teacher"] == "experts" and config["algo"]["hidden"] == [256, 256, 128]
    d = ExpertDistiller(_expert_cfg(tmp_path / "probe", 1))
    agents, algo = load_agents(straight, d.env)
    assert algo == "mappo" and set(agents) == set(AGENTS)
    std = agents["catcher"].actor.log_std.exp()
    torch.testing.assert_close(std, torch.full_like(std, 0.05))  # init_std: MAPPO's starting sigma


def test_expert_dagger_trains_only_the_chosen_agents(tmp_path):
    d = ExpertDistiller(_expert_cfg(tmp_path, 1, agents=("catcher",)))
    before = {k: v.clone() for k, v in d.student["thrower"].state_dict().items()}
    d.start_round()
    d.collect(beta=0.0)  # the student acts, but the thrower is always the expert
    d.fit()
    after = d.student["thrower"].state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    with pytest.raises(ValueError, match="agents"):
        _expert_cfg(tmp_path, 1, agents=("juggler",))
    with pytest.raises(ValueError, match="lr_final"):
        _expert_cfg(tmp_path, 1, lr_final=1.0)


@pytest.fixture(scope="module")
def env():
    return make_env("cube", 1, randomize=False, num_threads=1, seed=0)


def test_progress_tracking_follows_the_clock_while_the_arm_keeps_up(env):
    env.reset(seed=0)
    th = ScriptedThrower(env, ScriptedThrowerConfig(track="progress", **FAST), seed=0)
    hold = env.hold_action()["catcher"]
    for _ in range(40):
        action = th.act()
        assert th.progress[0] == env.episode_length[0]  # tracking within tolerance: the clock
        env.step({"thrower": action, "catcher": hold})


def test_progress_tracking_waits_for_a_stalled_arm(env):
    env.reset(seed=0)
    cfg = ScriptedThrowerConfig(track="progress", reaction_delay=(0.0, 0.0), **FAST)
    th = ScriptedThrower(env, cfg, seed=0)
    still = env.hold_action()
    seen = []
    for _ in range(60):
        th.act()
        seen.append(th.progress[0])
        env.step(still)  # the arm is held still: it never follows the plan
    assert seen[-1] < 30 and seen[-1] == seen[-10]  # the plan waits where the arm is
    # The label there is the plan's own velocity at that step plus the position feedback.
    p, q = seen[-1], env.gather("qpos")[0, th.arm_qpos]
    expect = (th.q_plan[0, p + 1] - th.q_plan[0, p]) / th.dt + cfg.position_gain * (th.q_plan[0, p] - q)
    th.act()
    np.testing.assert_allclose(th.label[0, :7], np.clip(expect / th.vmax, -1, 1), atol=1e-9)


def test_windup_start_speed_starts_the_plan_at_that_share_of_the_mean_speed(env):
    env.reset(seed=0)
    cfg = ScriptedThrowerConfig(windup_start_speed=1.0, reaction_delay=(0.0, 0.0), rehearsals=0)
    th = ScriptedThrower(env, cfg, seed=0)
    th.plan(np.array([0]))
    q = th.q_plan[0]
    moving = np.flatnonzero(np.abs(q - q[0]).max(axis=1) > 0)
    k0 = moving[0] - 1  # the last step at q_0
    first = (q[k0 + 1] - q[k0]) / th.dt
    assert np.linalg.norm(first) > 0.5 * np.linalg.norm(q[moving[0] + 20] - q[0]) / (21 * th.dt)
    with pytest.raises(ValueError, match="windup_start_speed"):
        ScriptedThrowerConfig(windup_start_speed=-1.0)
    with pytest.raises(ValueError, match="track"):
        ScriptedThrowerConfig(track="clock")


def _bc_cfg(out, rounds) -> BCDaggerConfig:
    thrower = ScriptedThrowerConfig(**FAST)
    return BCDaggerConfig(out=out, objects="cube", rounds=rounds, thrower=thrower, **SMALL)


def test_pi_star_dagger_labels_resume_and_sigma(tmp_path):
    d = HumanDagger(_bc_cfg(tmp_path / "probe", 1))
    stats = d.collect(beta=1.0)
    assert stats["followed_expert"] == 1.0
    x, y = d.obs[0], d.labels[0]
    assert x.shape == (24, 19) and y.shape == (24, 13)
    # The first step's label is the scripted thrower's clean action from the reset state.
    probe_env = make_env("cube", 2, True, 0, 0)
    probe_env.reset(seed=int(np.random.SeedSequence([0, 0]).generate_state(1)[0]))
    expert = ScriptedThrower(probe_env, ScriptedThrowerConfig(**FAST), seed=0)
    expert.rng = np.random.default_rng([0, 0])
    expert.act()
    np.testing.assert_allclose(y[:2], expert.label.astype(np.float32))

    straight, split = tmp_path / "straight", tmp_path / "split"
    dagger_bc(_bc_cfg(straight, 2))
    dagger_bc(_bc_cfg(split, 1))
    dagger_bc(_bc_cfg(split, 2))
    a, b = load_human_policy(straight), load_human_policy(split)
    for k, v in a.state_dict().items():
        torch.testing.assert_close(v, b.state_dict()[k], rtol=0, atol=0)
    assert (a.std >= a.cfg.min_std).all() and torch.isfinite(a.std).all()
    resolved = json.loads((straight / "config.json").read_text())
    assert resolved["rounds"] == 2 and resolved["steps"]["train"] == 48

    report = eval_bc(
        BCEvalConfig(
            checkpoint=straight / "policy.pt",
            objects="cube",
            episodes_per_object=1,
            num_envs=1,
            randomize=True,
            out=tmp_path / "eval",
        )
    )
    assert "DAgger rounds" in report
    result = json.loads((tmp_path / "eval" / "bc_eval.json").read_text())
    for key in ("within_5cm", "within_10cm", "scripted_within_5cm"):
        assert 0.0 <= result[key] <= 1.0
    assert result["within_5cm"] <= result["within_10cm"] and result["randomize"] is True
    # Human-likeness of both throwers (this barely trained pi* may not throw), and their ratio.
    mine, scripted = result["human_likeness"], result["scripted_human_likeness"]
    assert mine["jerk_rms"] > 0 and all(scripted[k] > 0 for k in ("jerk_rms", "apex", "curvature"))
    for key in ("jerk_rms", "apex", "curvature"):
        assert result["human_likeness_ratio"][key] == pytest.approx(mine[key] / scripted[key], nan_ok=True)
    assert "human-likeness (pi*, means): arm jerk RMS" in report
    assert replace(_bc_cfg(straight, 1), rounds=3).rounds == 3
    with pytest.raises(ValueError, match="beta_decay"):
        replace(_bc_cfg(straight, 1), beta_decay=2.0)


def test_pi_star_is_trained_and_measured_under_the_thrower_arm_filter(tmp_path):
    # No acting filter of its own (the default writes 0.25: the next test): it acts as trained.
    cfg = replace(_bc_cfg(tmp_path / "filtered", 1), action_filter=0.5, checkpoint_action_filter=None)
    assert HumanDagger(cfg).env.cfg.action_filter == (0.5, 1.0)
    dagger_bc(cfg)
    assert json.loads((tmp_path / "filtered" / "config.json").read_text())["dagger"]["action_filter"] == 0.5
    assert trained_action_filter(tmp_path / "filtered") == 0.5
    assert trained_action_filter(tmp_path / "nothing_here") == 1.0
    small = {"objects": "cube", "episodes_per_object": 1, "num_envs": 1, "compare_scripted": False}
    for given, used in ((None, 0.5), (1.0, 1.0)):
        out = tmp_path / f"eval_{given}"
        report = eval_bc(
            BCEvalConfig(
                checkpoint=tmp_path / "filtered" / "policy.pt", action_filter=given, out=out, **small
            )
        )
        assert f"thrower arm filter weight: {used:g}" in report
        assert json.loads((out / "bc_eval.json").read_text())["action_filter"] == used
    with pytest.raises(ValueError, match=r"BCDaggerConfig.action_filter must be in \(0, 1\]"):
        replace(cfg, action_filter=0.0)
    with pytest.raises(ValueError, match=r"BCEvalConfig.action_filter must be in \(0, 1\]"):
        BCEvalConfig(action_filter=1.5)


def test_pi_star_acts_under_its_checkpoint_filter_where_one_is_written(tmp_path):
    cfg = replace(_bc_cfg(tmp_path / "acting", 1), action_filter=0.5)
    assert cfg.checkpoint_action_filter == 0.25  # the default, chosen on seeds 11-13
    assert HumanDagger(cfg).env.cfg.action_filter == (0.5, 1.0)  # trained under its own filter
    dagger_bc(cfg)
    # The same labels and weights as without the field: training does not read it.
    plain = replace(cfg, out=tmp_path / "plain", checkpoint_action_filter=None)
    dagger_bc(plain)
    for k, v in load_human_policy(tmp_path / "acting").state_dict().items():
        torch.testing.assert_close(v, load_human_policy(tmp_path / "plain").state_dict()[k], rtol=0, atol=0)
    assert trained_action_filter(tmp_path / "acting") == 0.5
    assert acting_action_filter(tmp_path / "acting") == 0.25
    assert acting_action_filter(tmp_path / "plain") == 0.5
    assert acting_action_filter(tmp_path / "nothing_here") == 1.0
    small = {"objects": "cube", "episodes_per_object": 1, "num_envs": 1, "compare_scripted": False}
    report = eval_bc(BCEvalConfig(checkpoint=tmp_path / "acting" / "policy.pt", out=tmp_path / "ev", **small))
    assert "thrower arm filter weight: 0.25" in report
    assert json.loads((tmp_path / "ev" / "bc_eval.json").read_text())["action_filter"] == 0.25
    with pytest.raises(ValueError, match=r"BCDaggerConfig.checkpoint_action_filter must be in \(0, 1\]"):
        replace(cfg, checkpoint_action_filter=1.5)


def test_a_student_only_thrower_acts_with_its_network_and_does_not_learn(tmp_path):
    first = tmp_path / "first"
    distill_experts(_expert_cfg(first, 1))
    cfg = _expert_cfg(
        tmp_path / "second",
        1,
        agents=("catcher",),
        student_only=("thrower",),
        init_from=first / "checkpoint.pt",
    )
    d = ExpertDistiller(cfg)
    start = torch.load(first / "checkpoint.pt", weights_only=False)["agents"]
    for k, v in d.student["thrower"].state_dict().items():
        torch.testing.assert_close(v, start["thrower"][k], rtol=0, atol=0)  # started from init_from
    d.start_round()
    own = torch.as_tensor(d.env.last_obs["thrower"], dtype=torch.float32)
    with torch.no_grad():
        mine = d.student["thrower"].actor(own).numpy()
    sent, step = [], d.env.step
    d.env.step = lambda actions: sent.append(actions) or step(actions)
    d.collect(beta={"thrower": 1.0, "catcher": 1.0})  # even where the experts would act
    # The env got the thrower's own action on the first step, not the expert's label.
    np.testing.assert_allclose(sent[0]["thrower"], mine, rtol=1e-6)
    assert not np.allclose(sent[0]["thrower"], d.data["thrower_label"][0])
    d.fit()
    for k, v in d.student["thrower"].state_dict().items():
        torch.testing.assert_close(v, start["thrower"][k], rtol=0, atol=0)  # it did not learn
    with pytest.raises(ValueError, match="student_only needs init_from"):
        _expert_cfg(tmp_path, 1, agents=("catcher",), student_only=("thrower",))
    with pytest.raises(ValueError, match="student_only must be agents that do not learn"):
        _expert_cfg(tmp_path, 1, student_only=("thrower",), init_from=first / "checkpoint.pt")


def test_follow_through_hands_the_thrower_to_its_student_only_after_the_release(tmp_path):
    d = ExpertDistiller(_expert_cfg(tmp_path, 1, follow_through=1.0))
    d.start_round()
    scripted = d.pair.thrower.scripted
    handed = []
    for _ in range(90):
        labels = d.labels()
        mask = d.teacher_acts("thrower", np.ones((2, 1), dtype=bool))[:, 0]
        after = scripted.step_index >= scripted.release_step + 2
        np.testing.assert_array_equal(mask, ~after)  # the expert throws; the student follows through
        assert d.teacher_acts("catcher", np.ones((2, 1), dtype=bool)).all()
        handed.append(~mask)
        d.env.step(d.teacher_actions(labels))
    handed = np.array(handed)
    assert handed.any(axis=0).all() and not handed[:30].any()
    none = ExpertDistiller(_expert_cfg(tmp_path / "none", 1))
    none.start_round()
    none.labels()
    assert none.teacher_acts("thrower", np.ones((2, 1), dtype=bool)).all()
    with pytest.raises(ValueError, match=r"follow_through must be in \[0, 1\]"):
        _expert_cfg(tmp_path, 1, follow_through=1.5)


def test_feature_input_noise_is_on_the_features_alone_and_reaches_the_fit(tmp_path):
    d = ExpertDistiller(_expert_cfg(tmp_path / "noisy", 1, feature_input_noise=0.05))
    for a in AGENTS:
        std = d.input_noise(a).numpy()
        part = d.env.layout.features(a)
        np.testing.assert_array_equal(std[part], np.full(part.stop - part.start, 0.05, np.float32))
        assert std.sum() == pytest.approx(0.05 * (part.stop - part.start))
    assert ExpertDistiller(_expert_cfg(tmp_path / "probe", 1)).input_noise("thrower") is None
    plain, noisy = tmp_path / "plain", tmp_path / "noisy2"
    distill_experts(_expert_cfg(plain, 1))
    distill_experts(_expert_cfg(noisy, 1, feature_input_noise=0.05))
    a, b = (torch.load(p / "checkpoint.pt", weights_only=False) for p in (plain, noisy))
    np.testing.assert_array_equal(
        np.load(plain / "dataset.npz")["thrower_obs"], np.load(noisy / "dataset.npz")["thrower_obs"]
    )
    w = "actor.net.0.weight"
    assert not torch.equal(a["agents"]["thrower"][w], b["agents"]["thrower"][w])
    with pytest.raises(ValueError, match="ExpertDistillConfig.feature_input_noise must be >= 0"):
        _expert_cfg(tmp_path, 1, feature_input_noise=-0.1)


def test_a_student_starts_from_a_merged_pair_with_its_widths(tmp_path):
    merged = "checkpoints/mappo_cpu_geometric/checkpoint.pt"  # `dydex merge`: catcher 4608 wide, thrower 256
    cfg = _expert_cfg(tmp_path / "run", 1, agents=("catcher",), student_only=("thrower",), init_from=merged)
    d = ExpertDistiller(cfg)
    start = load(merged)["agents"]  # the inner layers' diagonal blocks, dense
    for a, width in (("catcher", 4608), ("thrower", 256)):
        weights = d.student[a].state_dict()
        assert weights["actor.net.0.weight"].shape[0] == width
        for k, v in weights.items():
            torch.testing.assert_close(v, start[a][k], rtol=0, atol=0)
    (tmp_path / "bare").mkdir()
    torch.save({"agents": start}, tmp_path / "bare" / "checkpoint.pt")
    with pytest.raises(ValueError, match="no config.json beside"):
        _expert_cfg(tmp_path, 1, init_from=tmp_path / "bare" / "checkpoint.pt")


def test_pi_star_input_noise_reaches_q_throw_and_p_target_only(tmp_path):
    d = HumanDagger(replace(_bc_cfg(tmp_path / "noisy", 1), input_noise=0.05, epochs=1))
    d.collect(beta=1.0)
    seen, forward = [], d.policy.forward
    d.policy.forward = lambda x: (seen.append(x.detach().clone()), forward(x))[1]
    d.fit()
    x = torch.as_tensor(np.concatenate(d.obs))
    fed = torch.cat(seen[:-1])  # the minibatches; the last call is the final MSE on x itself
    assert len(fed) == len(x)
    # Rows are shuffled: match each fed row to its recorded one by p_obj, which stays exact.
    match = torch.cdist(fed[:, 16:].double(), x[:, 16:].double()).argmin(1)
    torch.testing.assert_close(fed[:, 16:], x[match, 16:], rtol=0, atol=0)
    noise = fed[:, :16] - x[match, :16]
    assert 0.03 < noise.std().item() < 0.07 and abs(noise.mean().item()) < 0.01
    torch.testing.assert_close(seen[-1], x, rtol=0, atol=0)
    with pytest.raises(ValueError, match="BCDaggerConfig.input_noise must be >= 0"):
        replace(_bc_cfg(tmp_path, 1), input_noise=-0.1)


def test_human_likeness_hooks_give_the_throw_figures_of_the_recorded_episode():
    from dydex.demos.evaluate import human_likeness_hooks, mean_human_likeness, run_episodes
    from dydex.eval.metrics import jerk_rms

    env = make_env("cube", 1, False, 0, 0)
    frame, figures = human_likeness_hooks(env)
    kept = {}

    def keep(episode):
        kept["frames"] = {k: v.copy() for k, v in episode.frames.items()}
        figures(episode)

    thrower = ScriptedThrower(env, ScriptedThrowerConfig(**FAST), seed=0)
    (episode,) = run_episodes(env, lambda env, obs: thrower.act(), 1, 0, frame_fn=frame, on_episode=keep)
    q, touch = kept["frames"]["q_arm"], kept["frames"]["touch"]
    assert q.shape == (len(episode.p_obj) - 1, 7) and touch[0]  # the object starts in the hand
    window = int(np.argmax(episode.hit[1:])) if episode.hit[1:].any() else len(q)
    assert episode.extras["human"]["jerk_rms"] == pytest.approx(jerk_rms(q[: max(window, 1)], env.step_dt))
    assert episode.extras["human"]["apex"] > 0  # a thrown cube rises after its release
    assert mean_human_likeness([episode]) == episode.extras["human"]


def test_catch_weight_weighs_the_catchers_samples_from_the_throw_to_the_window_after_contact(tmp_path):
    from dydex.experts.catcher import BRAKE, INTERCEPT

    d = ExpertDistiller(_expert_cfg(tmp_path / "w", 1, catch_weight=4.0, catch_window=0.1))
    assert ExpertDistiller(_expert_cfg(tmp_path / "plain", 1)).sample_weights() is None
    d.start_round()
    c, seen = d.pair.catcher, set()
    for _ in range(150):  # past the throw, the catch and the window after it
        labels = d.labels()
        w = d.sample_weights()
        since = d.env.episode_length - c.brake_start
        catching = (c.phase == INTERCEPT) | ((c.phase == BRAKE) & (since < 6))  # 0.1 s: 6 steps of 1/60 s
        np.testing.assert_array_equal(w["catcher"], np.where(catching, 4.0, 1.0))
        assert set(w) == {"catcher"}  # the thrower's samples weigh 1
        seen |= set(np.unique(w["catcher"]).tolist())
        d.env.step(d.teacher_actions(labels))
    assert seen == {1.0, 4.0}
    with pytest.raises(ValueError, match="ExpertDistillConfig.catch_weight must be > 0"):
        _expert_cfg(tmp_path, 1, catch_weight=0.0)


def test_a_dataset_written_without_sample_weights_resumes_with_weights_of_one(tmp_path):
    distill_experts(_expert_cfg(tmp_path, 1))
    data = dict(np.load(tmp_path / "dataset.npz"))
    np.testing.assert_array_equal(data["catcher_weight"], np.ones(24, np.float32))  # 12 steps x 2 envs
    np.savez(tmp_path / "dataset.npz", **{k: v for k, v in data.items() if not k.endswith("_weight")})
    distill_experts(_expert_cfg(tmp_path, 2))
    resumed = np.load(tmp_path / "dataset.npz")
    np.testing.assert_array_equal(resumed["thrower_weight"], np.ones(48, np.float32))
    np.testing.assert_array_equal(resumed["catcher_obs"][:24], data["catcher_obs"])


def test_average_weight_reaches_the_distillation_env_and_is_checked_there(tmp_path):
    cfg = _expert_cfg(tmp_path, 1, averaged=("catcher.q",), average_weight=0.5)
    env = cfg.env_config()
    assert env.averaged == ("catcher.q",) and env.average_weight == 0.5
    with pytest.raises(ValueError, match="average_weight"):
        _expert_cfg(tmp_path, 1, average_weight=1.5).env_config()


def test_off_fixes_randomisation_terms_of_the_distillation_env(tmp_path):
    env = _expert_cfg(tmp_path, 1, off=("obs_noise", "joint_damping")).env_config()
    assert env.randomization.obs_noise_std == 0.0 and not env.randomization.joint_damping
    assert env.randomization.friction  # the others stay on
    parts = _expert_cfg(tmp_path, 1, noise_parts=("catcher.q",)).env_config().randomization.obs_noise_parts
    assert parts == ("catcher.q",)
    assert _expert_cfg(tmp_path, 1, feature_history=12).env_config().history == 12
    with pytest.raises(ValueError, match="ExpertDistillConfig.off"):
        _expert_cfg(tmp_path, 1, off=("gravity",))


def test_lost_weight_weighs_the_samples_of_an_episode_the_student_catcher_lost(tmp_path):
    d = ExpertDistiller(_expert_cfg(tmp_path, 1, agents=("catcher",), lost_weight=4.0))
    step, calls = d.env.step, []

    def step_ending_env0_lost_at_the_fifth(actions):  # the env's own episode goes on; the log ends one
        out = step(actions)
        calls.append(1)
        info = dict(out[4], done=np.array([len(calls) == 5, False]), success=np.zeros(2, bool))
        return (*out[:4], info)

    d.env.step = step_ending_env0_lost_at_the_fifth
    d.start_round()
    stats = d.collect({"thrower": 1.0, "catcher": 0.0})  # the catcher's student acts throughout
    w = np.stack(d.data["catcher_weight"])
    assert w.shape == (12, 2)
    np.testing.assert_array_equal(w[:5, 0], 4.0)  # the lost episode's five samples
    np.testing.assert_array_equal(w[5:, 0], 1.0)  # the next episode's, not (yet) lost
    np.testing.assert_array_equal(w[:, 1], 1.0)
    np.testing.assert_array_equal(np.stack(d.data["thrower_weight"]), 1.0)  # the thrower does not learn
    assert stats["student_lost"] == 1 and stats["gap_lost"] > 0 and np.isnan(stats["gap_held"])
    with pytest.raises(ValueError, match="ExpertDistillConfig.lost_weight must be > 0"):
        _expert_cfg(tmp_path, 1, lost_weight=0.0)
