"""Running averages of observation parts (`EnvConfig.averaged`): m_t = w o_t + (1 - w) m_{t-1}."""

import numpy as np
import pytest

from dydex.envs import EnvConfig, HandoverEnv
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
