"""Running averages of observation parts (`EnvConfig.averaged`): m_t = w o_t + (1 - w) m_{t-1}."""

import numpy as np
import pytest

from dydex.envs import EnvConfig, HandoverEnv
from dydex.envs.averages import track, visible_flags
from dydex.envs.layout import DEFAULT_LAYOUT, make_layout

PARTS = ("thrower.p_target", "thrower.f", "catcher.p_target")


def _env(**kw) -> HandoverEnv:
    cfg = EnvConfig(
        num_envs=3, objects="cube,sphere", num_threads=1, averaged=PARTS, average_weight=0.25, **kw
    )
    return HandoverEnv(cfg, seed=5)


def _actions(env, rng):
    return {a: rng.uniform(-0.3, 0.3, (env.num_envs, env.layout.action[a].dim)) for a in env.possible_agents}


def test_layout_appends_one_average_per_named_part():
    lay = make_layout(thrower_history=2, averaged=PARTS)
    t = lay.obs["thrower"]
    assert t.names == ("q", "p_target", "f", "q_prev", "p_target_avg", "f_avg")
    assert t.dim == 24 + 13 + 3 + 8 and t["f_avg"] == slice(40, 48)
    assert lay.obs["catcher"].names == ("q", "p_target", "tau_f", "p_target_avg")
    assert lay.state.dim == DEFAULT_LAYOUT.state.dim + 13 + 11 + 3
    for bad in ("thrower.tau_f", "catcher.q_prev", "pilot.q"):
        with pytest.raises(ValueError, match=f"averaged part '{bad}' must be one of"):
            make_layout(averaged=(bad,))
    with pytest.raises(ValueError, match="EnvConfig.average_weight must be in"):
        EnvConfig(average_weight=0.0)


def test_each_average_folds_in_the_observed_values_and_restarts_at_a_reset():
    env = _env(episode_length_s=0.1)  # 6 control steps: resets inside the run
    lay = env.layout.obs
    obs = env.reset(seed=2)
    m = {p: lay[p.split(".")[0]].read(obs[p.split(".")[0]], p.split(".")[1]).copy() for p in PARTS}
    for p in PARTS:
        a, part = p.split(".")
        np.testing.assert_array_equal(lay[a].read(obs[a], f"{part}_avg"), m[p])
    rng = np.random.default_rng(0)
    resets = 0
    for _ in range(14):
        obs, *_, info = env.step(_actions(env, rng))
        done = info["done"]
        resets += int(done.any())
        for p in PARTS:
            a, part = p.split(".")
            if done.any():
                seen = lay[a].read(info["final_obs"][a], part)
                final = 0.25 * seen + 0.75 * m[p]
                np.testing.assert_allclose(
                    lay[a].read(info["final_obs"][a], f"{part}_avg")[done], final[done]
                )
                state = info["final_state"][:, env.layout.state[f"{a}.{part}_avg"]]
                np.testing.assert_allclose(state[done], final[done])
            o = lay[a].read(obs[a], part)
            m[p] = np.where(done[:, None], o, 0.25 * o + 0.75 * m[p])
            np.testing.assert_allclose(lay[a].read(obs[a], f"{part}_avg"), m[p], rtol=0, atol=1e-12)
    assert resets == 2
    # The noise on p_target is per step: its average is closer to the true target than one reading.
    target = env.target
    assert (
        np.abs(lay["thrower"].read(obs["thrower"], "p_target_avg") - target).mean()
        < np.abs(lay["thrower"].read(obs["thrower"], "p_target") - target).mean()
    )


def test_the_tracker_follows_a_steady_rate_without_lag_and_restarts_at_a_visibility_flip():
    # An alpha-beta tracker (average_trend > 0) of a ramp o_t = 0.2 + 0.01 t with N(0, 0.02) noise.
    rng = np.random.default_rng(0)
    t = np.arange(200)
    clean = 0.2 + 0.01 * t
    level, trend = np.full((1, 1), clean[0]), np.zeros((1, 1))
    lag = []
    for k in t[1:]:
        level, trend = track(level, trend, np.array([[clean[k] + rng.normal(0, 0.02)]]), 0.3, 0.05, None)
        lag.append(level[0, 0] - clean[k])
    assert abs(trend[0, 0] - 0.01) < 0.002  # the rate, per step
    assert abs(np.mean(lag[50:])) < 0.005 and np.std(lag[50:]) < 0.015  # no lag, less than the raw noise
    # The running average (b = 0) of the same ramp lags by (1 - w) / w steps of 0.01.
    m = np.full((1, 1), clean[0])
    for k in t[1:]:
        m, _ = track(m, np.zeros((1, 1)), np.array([[clean[k]]]), 0.3, 0.0, None)
    np.testing.assert_allclose(clean[-1] - m[0, 0], 0.01 * 0.7 / 0.3, rtol=1e-6)
    # One step by hand: p = 1.0 + 0.1, r = 1.5 - 1.1 = 0.4 -> m = 1.1 + 0.3 * 0.4, v = 0.1 + 0.05 * 0.4.
    m, v = track(np.array([[1.0]]), np.array([[0.1]]), np.array([[1.5]]), 0.3, 0.05, None)
    np.testing.assert_allclose([m[0, 0], v[0, 0]], [1.22, 0.12])
    # A frame of f whose visible flag flips restarts: m = o, v = 0; the other frame tracks on.
    flags = visible_flags("catcher", "tau_f", 16)
    np.testing.assert_array_equal(flags, [7, 15])
    old = np.concatenate([np.zeros(8), np.full(8, 0.5)])[None]
    old[0, 15] = 1.0
    seen = np.full((1, 16), 0.6)
    seen[0, 7] = seen[0, 15] = 1.0
    m, v = track(old, np.zeros((1, 16)), seen, 0.3, 0.05, flags)
    np.testing.assert_allclose(m[0, :8], seen[0, :8])
    np.testing.assert_allclose(v[0, :8], 0.0)
    np.testing.assert_allclose(m[0, 8:15], 0.5 + 0.3 * 0.1)
    np.testing.assert_allclose(v[0, 8:15], 0.05 * 0.1)
    assert visible_flags("catcher", "q", 13) is None


def test_the_env_tracks_its_parts_and_shows_their_rates():
    parts = ("thrower.f", "catcher.tau_f")
    lay = make_layout(averaged=parts, trend=True)
    assert lay.obs["catcher"].names == ("q", "p_target", "tau_f", "tau_f_avg", "tau_f_vel")
    assert lay.obs["thrower"].names == ("q", "p_target", "f", "f_avg", "f_vel")
    with pytest.raises(ValueError, match=r"EnvConfig.average_trend must be in \[0, 1\)"):
        EnvConfig(average_trend=1.0)
    cfg = EnvConfig(
        num_envs=2, objects="cube", num_threads=1, averaged=parts, average_weight=0.3, average_trend=0.05
    )
    env = HandoverEnv(cfg, seed=3)
    obs_lay = env.layout.obs
    obs = env.reset(seed=1)
    m = {a: obs_lay[a].read(obs[a], p).copy() for a, p in (s.split(".") for s in parts)}
    v = {a: np.zeros_like(x) for a, x in m.items()}
    rng = np.random.default_rng(1)
    for _ in range(10):
        obs, *_, info = env.step(_actions(env, rng))
        assert not info["done"].any()
        for a, p in (s.split(".") for s in parts):
            flags = visible_flags(a, p, obs_lay[a].size(p))
            m[a], v[a] = track(m[a], v[a], obs_lay[a].read(obs[a], p), 0.3, 0.05, flags)
            np.testing.assert_allclose(obs_lay[a].read(obs[a], f"{p}_avg"), m[a], atol=1e-12)
            np.testing.assert_allclose(obs_lay[a].read(obs[a], f"{p}_vel"), v[a], atol=1e-12)
    assert np.abs(v["catcher"]).max() > 0
    # The trackers are part of the env's state: a restored env goes on as the original does.
    saved = env.state_dict()
    twin = HandoverEnv(cfg, seed=3)
    twin.reset(seed=1)
    twin.load_state_dict(saved)
    a1 = _actions(env, np.random.default_rng(2))
    np.testing.assert_array_equal(env.step(a1)[0]["catcher"], twin.step(a1)[0]["catcher"])
