"""`dydex experts mix`: students and experts per agent, on the same seeds."""

import json

import numpy as np
import pytest

from dydex.envs import EnvConfig, HandoverEnv
from dydex.envs.config import RandomizationConfig
from dydex.experts.catcher import ScriptedCatcherConfig
from dydex.experts.mix import MixConfig, run_mix

GEOMETRIC = "checkpoints/mappo_cpu_geometric"
SMALL = dict(checkpoint=GEOMETRIC, episodes=2, num_envs=2, objects="cube,sphere", seed=3)


def test_students_given_every_expert_action_are_the_expert_pair(tmp_path):
    experts = run_mix(MixConfig(thrower="expert", catcher="expert", **SMALL))
    every_part = tuple(f"{a}.{p}" for a in ("thrower", "catcher") for p in ("arm", "hand"))
    handed = run_mix(MixConfig(expert_actions=every_part, out=tmp_path / "mix.json", **SMALL))
    assert handed["episodes"] == experts["episodes"] == 2
    assert (handed["success"], handed["hit"], handed["failures"]) == (
        experts["success"],
        experts["hit"],
        experts["failures"],
    )
    written = json.loads((tmp_path / "mix.json").read_text())
    assert written["success"] == handed["success"] and written["config"]["expert_actions"] == list(every_part)


def test_the_catchers_settings_reach_it_and_before_reset_sees_each_finished_episode():
    cfg = MixConfig(thrower="expert", catcher="expert", **SMALL)
    ended = []
    default = run_mix(cfg)
    same = run_mix(
        cfg,
        catcher=ScriptedCatcherConfig(),
        before_reset=lambda env, ids: ended.append((ids.copy(), env.episode_length[ids].copy())),
    )
    assert (same["success"], same["failures"]) == (default["success"], default["failures"])
    assert default["success"] == 1.0
    # Both episodes run to the 3 s time-out (180 steps) and the hook sees them before the reset.
    assert len(ended) == 1
    np.testing.assert_array_equal(ended[0][0], [0, 1])
    np.testing.assert_array_equal(ended[0][1], [180, 180])
    # A palm kept within 1 cm of its ready position drops one of the two objects.
    held_back = run_mix(cfg, catcher=ScriptedCatcherConfig(max_reach=0.01))
    assert held_back["success"] == 0.5 and held_back["failures"]["object_fell"] == 1


def test_the_noise_goes_on_the_named_parts_only():
    rand = RandomizationConfig(obs_noise_parts=("catcher.p_target",))
    env = HandoverEnv(EnvConfig(num_envs=3, objects="cube", num_threads=1, randomization=rand), seed=1)
    obs = env.reset(seed=1)
    lay = env.layout.obs
    noise = {a: obs[a] - env.obs_bias[a] for a in obs}
    target = lay["catcher"].read(noise["catcher"], "p_target") - env.target
    assert np.abs(target).min() > 0 and np.abs(target).max() < 0.1
    np.testing.assert_allclose(lay["catcher"].read(noise["catcher"], "p_target") - target, env.target)
    np.testing.assert_allclose(lay["thrower"].read(noise["thrower"], "p_target"), env.target, atol=1e-12)
    np.testing.assert_allclose(
        lay["catcher"].read(noise["catcher"], "q"), env.joint_pos("catcher"), atol=1e-12
    )
    with pytest.raises(ValueError, match="obs_noise_parts: no observation part 'catcher.f'"):
        HandoverEnv(
            EnvConfig(
                num_envs=1, objects="cube", randomization=RandomizationConfig(obs_noise_parts=("catcher.f",))
            )
        )


@pytest.mark.parametrize(
    "bad, match",
    [
        (dict(thrower="teacher"), "MixConfig.thrower must be one of"),
        (dict(expert_actions=("catcher.wrist",)), "MixConfig.expert_actions"),
        (dict(off=("gravity",)), "MixConfig.off: 'gravity' is not"),
        (dict(episodes=0), "MixConfig.episodes must be >= 1"),
        (dict(action_noise=-0.1), r"MixConfig.action_noise must be in \[0, 1\], got -0.1"),
    ],
)
def test_bad_settings_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        MixConfig(**bad)


def test_a_thrower_from_another_checkpoint_acts_for_the_thrower(tmp_path):
    own = run_mix(MixConfig(**SMALL))
    other = run_mix(MixConfig(thrower_checkpoint=GEOMETRIC, **SMALL))  # the same actor, loaded apart
    assert (own["success"], own["hit"], own["failures"]) == (
        other["success"],
        other["hit"],
        other["failures"],
    )
    # A thrower that sees only q_t cannot act in the env of one that sees 4 frames of q.
    from dydex.demos.scripted import ScriptedThrowerConfig
    from dydex.experts.distill import ExpertDistillConfig, distill_experts

    run = distill_experts(
        ExpertDistillConfig(
            out=tmp_path / "h1", objects="cube", num_envs=1, rounds=1, steps_per_round=4, epochs=1,
            minibatch_size=4, thrower_history=1, thrower=ScriptedThrowerConfig(rehearsals=1),
        )
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"MixConfig: the thrower of .* observes \('q', 'p_target', 'f'\)"):
        run_mix(MixConfig(thrower_checkpoint=run, **SMALL))
    with pytest.raises(ValueError, match=r"MixConfig: the thrower of .* observes"):
        run_mix(MixConfig(ensemble=(run,), **SMALL))
    # An ensemble of the checkpoint with itself acts as the checkpoint (the mean of equal actions).
    doubled = run_mix(MixConfig(ensemble=(GEOMETRIC,), out=tmp_path / "doubled.json", **SMALL))
    assert json.loads((tmp_path / "doubled.json").read_text())["config"]["ensemble"] == [GEOMETRIC]
    assert (own["success"], own["hit"], own["failures"]) == (
        doubled["success"],
        doubled["hit"],
        doubled["failures"],
    )


def test_action_noise_is_the_envs_and_reaches_the_commands():
    cfg = MixConfig(action_noise=0.05, **SMALL)
    assert cfg.env_config().randomization.action_noise_std == 0.05
    assert MixConfig(**SMALL).env_config().randomization.action_noise_std == 0.002  # the checkpoint's
    env = HandoverEnv(cfg.env_config(), seed=3)
    env.reset(seed=3)
    hold = env.hold_action()
    idx = env.indices["catcher"]
    w = env.cfg.action_filter[1]
    ctrl = np.stack([env.actions_to_ctrl(hold) for _ in range(4000)])[100:, :, idx.actuators[idx.arm]]
    # The arm's commands low-pass the noisy still action: cmd = w a + (1 - w) cmd_prev, so their
    # stationary spread is 0.05 sqrt(w / (2 - w)), scaled by the arm's control range.
    expected = 0.05 * np.sqrt(w / (2.0 - w)) * idx.ctrl_hi[idx.arm]
    np.testing.assert_allclose(ctrl.std(axis=0).mean(axis=0), expected, rtol=0.15)


def test_expert_phase_picks_the_catchers_intercept_brake_window_and_hold():
    from types import SimpleNamespace

    from dydex.experts.catcher import BRAKE, INTERCEPT, READY, ScriptedCatcher
    from dydex.experts.mix import _in_phase

    catcher = ScriptedCatcher(HandoverEnv(EnvConfig(num_envs=4, objects="cube", num_threads=1), seed=0))
    assert catcher.dt == pytest.approx(1 / 60)
    catcher.phase[:] = [READY, INTERCEPT, BRAKE, BRAKE]
    catcher.brake_start[:] = [0, 0, 10, 10]
    experts, state = SimpleNamespace(catcher=catcher), SimpleNamespace(episode_step=np.array([5, 5, 21, 22]))
    # BRAKE_WINDOW 0.2 s is 12 steps of 1/60 s: 11 steps after the contact still brakes, 12 holds.
    np.testing.assert_array_equal(_in_phase(experts, state, "intercept"), [False, True, False, False])
    np.testing.assert_array_equal(_in_phase(experts, state, "brake"), [False, False, True, False])
    np.testing.assert_array_equal(_in_phase(experts, state, "hold"), [False, False, False, True])
    assert _in_phase(experts, state, "all") == slice(None)
    with pytest.raises(ValueError, match="MixConfig.expert_phase must be one of"):
        MixConfig(expert_phase="throw")
    with pytest.raises(ValueError, match="phase must be 'intercept', 'brake' or 'hold', got 'throw'"):
        catcher.in_phase(state.episode_step, "throw")
