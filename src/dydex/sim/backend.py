"""The simulation-backend seam: what an env needs from a batch of simulations, and how one is chosen.

`SimBackend` is the contract; `BatchedSim` (MuJoCo's CPU `mujoco.batch.Batch`) implements it. A
GPU backend (MuJoCo Warp) implements the same methods and registers itself under a name; the env
picks it by `EnvConfig.sim_backend`, and nothing in `dydex.envs` changes:

    register_backend("warp", "my_package.warp_sim:WarpSim")   # or a class
    EnvConfig(sim_backend="warp")

Every array is `(num_envs, ...)` in the model's units (metres, radians, seconds); env ids are
integer indices or a (num_envs,) boolean mask, None meaning all.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import mujoco
import numpy as np
import numpy.typing as npt


@runtime_checkable
class SimBackend(Protocol):
    """N copies of one MjModel, stepped together, with per-env model parameters."""

    model: mujoco.MjModel
    """The model every env was built from (per-env parameters live in the backend)."""
    num_envs: int

    # state and outputs
    def data(self, name: str) -> np.ndarray:
        """Live (num_envs, ...) array of MjData field `name` (state fields writable)."""
        ...

    @property
    def qpos(self) -> np.ndarray: ...

    @property
    def qvel(self) -> np.ndarray: ...

    def get_state(self, env_ids: npt.ArrayLike | None = None) -> np.ndarray:
        """Full integration state, enough to reproduce the next step. Shape: (n, nstate)."""
        ...

    def set_state(self, state: npt.ArrayLike, env_ids: npt.ArrayLike | None = None) -> None: ...

    # stepping
    def step(self, ctrl: npt.ArrayLike | None = None, nstep: int = 1) -> None:
        """Hold `ctrl` (num_envs, nu) for `nstep` physics steps of every env."""
        ...

    def forward(self, env_ids: npt.ArrayLike | None = None) -> None:
        """Recompute every derived field of the given envs from their state."""
        ...

    def reset(
        self, env_ids: npt.ArrayLike | None = None, keyframe: int | str = -1, forward: bool = True
    ) -> None:
        """Reset a subset to a keyframe (-1: the model defaults)."""
        ...

    def unstable(self) -> np.ndarray:
        """Which envs diverged or failed since their reset. Shape: (num_envs,) bool."""
        ...

    # sensors
    def contact_count(self, name: str) -> np.ndarray:
        """Contacts matched by contact sensor `name`. Shape: (num_envs,) int."""
        ...

    # per-env parameters
    def expand(self, field: str) -> np.ndarray:
        """Writable per-env values of model field `field`. Shape: (num_envs, *model.<field>.shape)."""
        ...

    def expanded(self, field: str) -> np.ndarray | None:
        """The per-env values of `field` if it was expanded, else None (all envs share the model's)."""
        ...

    def set_const(self, env_ids: npt.ArrayLike | None = None, forward: bool = True) -> None:
        """Recompute derived model constants after writing expanded fields."""
        ...

    # single-env views (rendering, scratch computations)
    def get_model(self, env: int, out: mujoco.MjModel | None = None) -> mujoco.MjModel: ...

    def get_data(self, env: int, forward: bool = True, out: mujoco.MjData | None = None) -> mujoco.MjData: ...


BackendFactory = Callable[..., SimBackend]
"""`factory(model, num_envs, num_threads, bind=...)` -> a SimBackend."""

_BACKENDS: dict[str, BackendFactory | str] = {"mujoco": "dydex.sim.batched:BatchedSim"}


def register_backend(name: str, factory: BackendFactory | str) -> None:
    """Make `EnvConfig(sim_backend=name)` build its simulations with `factory` (or "module:attr")."""
    _BACKENDS[name] = factory


def backend_names() -> tuple[str, ...]:
    return tuple(_BACKENDS)


def _resolve(path: str) -> Any:
    module, _, attr = path.partition(":")
    if not module or not attr:
        raise ValueError(f"an import path must read 'package.module:attribute', got {path!r}")
    return getattr(importlib.import_module(module), attr)


def make_backend(
    name: str, model: mujoco.MjModel, num_envs: int, num_threads: int = 0, bind: Sequence[str] = ()
) -> SimBackend:
    """A backend `name` (registered, or "module:attr") simulating `num_envs` copies of `model`."""
    factory = _BACKENDS.get(name, name if ":" in name else None)
    if factory is None:
        raise ValueError(f"unknown simulation backend {name!r}; registered: {sorted(_BACKENDS)}")
    if isinstance(factory, str):
        factory = _resolve(factory)
    return factory(model, num_envs, num_threads, bind=bind)


def step_reproduces(sim: SimBackend, ctrl: npt.ArrayLike | None = None, nstep: int = 1) -> np.ndarray:
    """Check bit-exact determinism: does repeating a step from the same state give the same state?

    Steps once, restores the state saved before, steps again with the same `ctrl`, and compares
    the two resulting full states bitwise (so NaN == NaN and 0.0 != -0.0). Leaves `sim` after the
    second step. Shape of the result: (num_envs,), bool.
    """
    before = sim.get_state()
    sim.step(ctrl, nstep)
    first = sim.get_state()
    sim.set_state(before)
    sim.step(ctrl, nstep)
    second = sim.get_state()
    return (first.view(np.uint64) == second.view(np.uint64)).all(axis=1)
