"""The simulation-backend seam: BatchedSim implements the protocol, the env takes any backend by name."""

import numpy as np
import pytest

from dydex.envs import EnvConfig, HandoverEnv, RandomizationConfig
from dydex.sim import BatchedSim, SimBackend, make_backend, register_backend
from dydex.sim.backend import backend_names


class CountingSim(BatchedSim):
    """A stand-in for another backend: BatchedSim that counts its physics steps."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.physics_steps = 0

    def step(self, ctrl=None, nstep: int = 1) -> None:
        self.physics_steps += nstep
        super().step(ctrl, nstep)


def _cfg(**kw) -> EnvConfig:
    return EnvConfig(
        num_envs=2, objects="cube", num_threads=1, randomization=RandomizationConfig(enabled=False), **kw
    )


def test_batched_sim_implements_the_protocol():
    env = HandoverEnv(_cfg())
    sim = env.groups[0].sim
    assert isinstance(sim, BatchedSim) and isinstance(sim, SimBackend)
    assert isinstance(make_backend("mujoco", sim.model, 3), BatchedSim)
    with pytest.raises(ValueError, match="unknown simulation backend 'warp'; registered: \\['mujoco'"):
        make_backend("warp", sim.model, 1)
    env.close()


@pytest.mark.parametrize("name", ["counting", f"{__name__}:CountingSim"])
def test_the_env_steps_a_backend_chosen_by_config(name):
    register_backend("counting", CountingSim)
    assert "counting" in backend_names()
    ref, env = HandoverEnv(_cfg(), seed=4), HandoverEnv(_cfg(sim_backend=name), seed=4)
    assert type(env.groups[0].sim).__name__ == "CountingSim"
    obs_a, obs_b = ref.reset(seed=1), env.reset(seed=1)
    for _ in range(3):
        actions = {a: np.full((2, 13), 0.1) for a in env.possible_agents}
        obs_a, *_ = ref.step(actions)
        obs_b, *_ = env.step(actions)
    assert env.groups[0].sim.physics_steps == 3 * env.cfg.decimation
    for a in env.possible_agents:
        np.testing.assert_array_equal(obs_a[a], obs_b[a])
    ref.close()
    env.close()
