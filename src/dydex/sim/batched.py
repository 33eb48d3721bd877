"""Many copies of one MuJoCo model stepped together on CPU threads.

`BatchedSim` wraps `mujoco.batch.Batch`: every environment is one row of full integration state
(`mjSTATE_INTEGRATION`); a call loads each row into an `MjData`, runs it on a thread pool and copies
the bound output fields back, bit-identically to a loop of `mj_step` over one `MjData` per
environment, at any thread count.

Timing of derived fields. State fields (`qpos`, `qvel`, `time`, ...) are always current. By default
(`current_derived=True`) every step ends with the position and velocity stages at the new state (as
`mj_step1`), so kinematics (`xpos`, `site_xpos`, ...), position/velocity sensors, `ncon` and contact
sensors reporting only position-stage data describe the current state. Acceleration-stage outputs
(`qacc`, `actuator_force`, `qfrc_actuator`, force sensors, contact sensors that report force) are
those of the last substep: the forces that produced the current state. The default persistent batch
(one MjData per env, ~0.3 MB each for the handover scene) reuses those stages in the next step, so
this costs nothing up to ~64 envs per batch; from ~256 envs on it measured ~25-30 % slower than
`persistent=False, current_derived=False` (likely cache misses), which gives what `mj_step` leaves: all
derived fields computed at the state before the last substep. `current_derived=True` without
persistence costs ~40 %. `reset`, `set_state` and `forward` make every output current.
See docs/benchmarks_sim.md.

Failures. MuJoCo handles a diverging simulation itself: when `qpos`, `qvel` or `qacc` holds NaN, Inf
or a value beyond `mjMAXVAL` it raises a warning and resets that simulation to the model defaults
inside `mj_step`, so NaN never reaches the state, but the environment silently restarts. An engine
error (e.g. arena overflow) leaves the simulation at its pre-call state. `unstable()` reports both, per
environment, until the environment is reset.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import mujoco
import mujoco.batch
import numpy as np
import numpy.typing as npt

from dydex.sim.contacts import Contact, ContactReadout, ContactSensorLayout, contact_list

EnvIds = npt.ArrayLike | None

# The full integration state: FULLPHYSICS (time, qpos, qvel, act, history, plugin, plastic), the user
# inputs (ctrl, applied forces, mocap, eq_active, userdata) and the solver warmstart, which the next
# step's result depends on bit-for-bit.
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

DEFAULT_BIND: tuple[str, ...] = (
    "qpos",
    "qvel",
    "ctrl",
    "act",
    "time",
    "qacc",
    "sensordata",
    "xpos",
    "xquat",
    "site_xpos",
    "site_xmat",
    "geom_xpos",
    "actuator_force",
    "qfrc_actuator",
    "ncon",
)
# unstable() reads these, so they are bound whatever the caller asks for
_REQUIRED_BIND = ("qpos", "qvel", "ctrl", "time", "qacc")

# Warnings that mean a simulation did not do what was asked: diverged and was reset by MuJoCo
# (BADQPOS/QVEL/QACC), ran with its controls zeroed (BADCTRL), or dropped contacts or constraints
# because the arena was full (CONTACTFULL/CNSTRFULL). mjWARN_INERTIA only flags the model.
UNSTABLE_WARNINGS: tuple[mujoco.mjtWarning, ...] = (
    mujoco.mjtWarning.mjWARN_CONTACTFULL,
    mujoco.mjtWarning.mjWARN_CNSTRFULL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
)
_UNSTABLE_IDS = np.array([int(w) for w in UNSTABLE_WARNINGS])


class BatchedSim(ContactReadout):
    """N copies of one MjModel stepped together on CPU threads, with per-env model parameters.

    Args:
        model: the model; the batch keeps its own copy, so later edits to `model` do not apply.
        num_envs: number of environments.
        num_threads: threads including the caller's; 0 for one per logical CPU.
        bind: MjData fields to bind at construction, so they are valid after every call.
        persistent: keep one MjData per environment instead of one per thread; makes
            `current_derived` free, costs cache at large `num_envs`.
        current_derived: end each step with the position/velocity stages at the new state, so
            kinematics and position/velocity sensors are current (see the module docstring).
        raise_errors: re-raise engine errors as `mujoco.batch.SimulationError` instead of recording
            them for `unstable()`.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        num_envs: int,
        num_threads: int = 0,
        bind: Sequence[str] = DEFAULT_BIND,
        *,
        persistent: bool = True,
        current_derived: bool = True,
        raise_errors: bool = False,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self._batch = mujoco.batch.Batch(model, num_envs, num_threads, persistent=persistent)
        self.model = model
        self.num_envs = int(num_envs)
        self.num_threads = self._batch.nthread
        self.persistent = persistent
        self.nstate = self._batch.nstate
        self.state_spec = STATE_SPEC
        self._stage = int(mujoco.mjtStage.mjSTAGE_VEL if current_derived else mujoco.mjtStage.mjSTAGE_NONE)
        self._raise_errors = raise_errors
        self._arrays: dict[str, np.ndarray] = {}
        self._sensors: dict[str, np.ndarray] = {}
        self._contact_layouts: dict[str, ContactSensorLayout] = {}
        self._failed = np.zeros(self.num_envs, bool)
        self._errors: dict[int, str] = {}
        self._scratch: mujoco.MjModel | None = None
        self._called = False
        for name in dict.fromkeys((*_REQUIRED_BIND, *bind)):
            self.data(name)
        self.reset()

    @property
    def batch(self) -> mujoco.batch.Batch:
        """The underlying `mujoco.batch.Batch`, for what this class does not wrap (ray, jac, rollout)."""
        return self._batch

    # ------------------------------------------------------------------ fields

    def data(self, name: str) -> np.ndarray:
        """Live (num_envs, ...) array of MjData field `name`, bound on first use.

        State fields (qpos, qvel, ctrl, act, time, mocap_pos, qfrc_applied, ...) are writable views
        of the state rows. Other fields are read-only outputs refreshed after every call. An output
        bound after the first call would read zeros until the next call, so binding one then runs
        `forward()` on every environment: it is valid at once, and all outputs then describe the
        current state (acceleration-stage ones with the current ctrl) until the next step.
        """
        array = self._arrays.get(name)
        if array is None:
            array = self._batch.bind(name)
            self._arrays[name] = array
            if self._called and not array.flags.writeable:
                self.forward()
        return array

    @property
    def qpos(self) -> np.ndarray:
        """Joint positions (m, rad, unit quaternions). Shape: (num_envs, nq). Writable state."""
        return self._arrays["qpos"]

    @property
    def qvel(self) -> np.ndarray:
        """Joint velocities (m/s, rad/s; free joints: world linear, local angular). Shape: (num_envs, nv)."""
        return self._arrays["qvel"]

    @property
    def ctrl(self) -> np.ndarray:
        """Actuator controls, in each actuator's units. Shape: (num_envs, nu). Writable state."""
        return self._arrays["ctrl"]

    @property
    def act(self) -> np.ndarray:
        """Actuator activations. Shape: (num_envs, na). Writable state."""
        return self.data("act")

    @property
    def time(self) -> np.ndarray:
        """Simulation time in s. Shape: (num_envs,). Writable state."""
        return self._arrays["time"]

    @property
    def qacc(self) -> np.ndarray:
        """Joint accelerations of the last substep. Shape: (num_envs, nv)."""
        return self._arrays["qacc"]

    @property
    def sensordata(self) -> np.ndarray:
        """All sensor outputs, concatenated. Shape: (num_envs, nsensordata)."""
        return self.data("sensordata")

    @property
    def xpos(self) -> np.ndarray:
        """Body frame positions, world frame, m. Shape: (num_envs, nbody, 3)."""
        return self.data("xpos")

    @property
    def xquat(self) -> np.ndarray:
        """Body frame orientations, world frame, (w, x, y, z). Shape: (num_envs, nbody, 4)."""
        return self.data("xquat")

    @property
    def site_xpos(self) -> np.ndarray:
        """Site positions, world frame, m. Shape: (num_envs, nsite, 3)."""
        return self.data("site_xpos")

    @property
    def site_xmat(self) -> np.ndarray:
        """Site orientations, world frame, row-major 3x3 flattened. Shape: (num_envs, nsite, 9)."""
        return self.data("site_xmat")

    @property
    def geom_xpos(self) -> np.ndarray:
        """Geom positions, world frame, m. Shape: (num_envs, ngeom, 3)."""
        return self.data("geom_xpos")

    @property
    def actuator_force(self) -> np.ndarray:
        """Actuator forces of the last substep (N or N m). Shape: (num_envs, nu)."""
        return self.data("actuator_force")

    @property
    def qfrc_actuator(self) -> np.ndarray:
        """Generalised actuator forces of the last substep. Shape: (num_envs, nv)."""
        return self.data("qfrc_actuator")

    @property
    def ncon(self) -> np.ndarray:
        """Number of contacts in each environment's contact list. Shape: (num_envs,), int32."""
        return self.data("ncon")

    def expand(self, field: str) -> np.ndarray:
        """Per-environment values of MjModel field `field` (or 'opt.<name>'), writable.

        Shape: (num_envs, *model.<field>.shape). After writing a field that mj_setConst reads
        (`mujoco.MjModel._setconst_inputs`: masses, inertias, body/geom poses, armature, ...), call
        `set_const()` so the derived constants follow.
        """
        return self._batch.expand(field)

    def expanded(self, field: str) -> np.ndarray | None:
        """The per-environment values of `field` if `expand` made them, else None (all share the model's)."""
        return self._batch.expanded(field)

    def set_const(self, env_ids: EnvIds = None, forward: bool = True) -> None:
        """Run mj_setConst per environment (after writing expanded fields it reads), then forward
        (unless `forward=False`: the caller forwards later)."""
        ids = self._ids(env_ids)
        self._batch.set_const(ids)
        if forward:
            self.forward(ids)

    def sensor(self, name: str) -> np.ndarray:
        """Live read-only slice of `sensordata` for sensor `name`. Shape: (num_envs, dim)."""
        view = self._sensors.get(name)
        if view is None:
            sensor = self.model.sensor(name)
            adr, dim = int(sensor.adr[0]), int(sensor.dim[0])
            view = self.sensordata[:, adr : adr + dim]
            self._sensors[name] = view
        return view

    # ------------------------------------------------------------------ stepping

    def step(self, ctrl: npt.ArrayLike | None = None, nstep: int = 1) -> None:
        """Set controls (if given) and advance every environment by `nstep` substeps of `model.opt.timestep`.

        Args:
            ctrl: controls held over the `nstep` substeps. Shape: (num_envs, nu). None keeps `self.ctrl`.
            nstep: number of `mj_step` calls per environment.
        """
        if ctrl is not None:
            ctrl = np.asarray(ctrl)
            expected = (self.num_envs, self.model.nu)
            if ctrl.shape != expected:
                raise ValueError(f"ctrl must have shape (num_envs, nu) = {expected}, got {ctrl.shape}")
            self.ctrl[...] = ctrl
        if nstep < 1:
            raise ValueError(f"nstep must be >= 1, got {nstep}")
        self._call(lambda: self._batch.step(None, nstep, self._stage))

    def forward(self, env_ids: EnvIds = None) -> None:
        """Run mj_forward on the given environments: every bound output describes their current state."""
        ids = self._ids(env_ids)
        if ids is not None and ids.size == 0:
            return
        self._call(lambda: self._batch.forward(ids))

    def reset(self, env_ids: EnvIds = None, keyframe: int | str = -1, forward: bool = True) -> None:
        """Reset environments to a keyframe (name or id; -1: model defaults) and run mj_forward.

        Clears their warnings and recorded errors. `env_ids` is None (all), integer ids or a
        (num_envs,) boolean mask. Raises `mujoco.batch.SimulationError` if the reset itself fails.
        `forward=False` skips mj_forward, for a reset followed by writes to the state and one
        `forward()` (derived fields are stale until then).
        """
        ids = self._ids(env_ids)
        if ids is not None and ids.size == 0:
            return
        key = self.model.key(keyframe).id if isinstance(keyframe, str) else int(keyframe)
        self._batch.reset(
            ids, key, stage=int(mujoco.mjtStage.mjSTAGE_ACC if forward else mujoco.mjtStage.mjSTAGE_NONE)
        )
        self._clear(ids)
        self._called = True

    def get_state(self, env_ids: EnvIds = None) -> np.ndarray:
        """Copy of the full integration state (`STATE_SPEC` = mjSTATE_INTEGRATION, in mj_getState order).

        Enough to reproduce the next step bit-for-bit: it includes ctrl, applied forces, mocap poses
        and the solver warmstart. Per-env model parameters (`expand`) are not part of it.
        Shape: (n, nstate), rows in the order of `env_ids`.
        """
        rows = self._rows(env_ids)
        return self._batch.state[rows].copy()

    def set_state(self, state: npt.ArrayLike, env_ids: EnvIds = None) -> None:
        """Write full integration states (from `get_state`) and run mj_forward on those environments.

        Clears their warnings and recorded errors. Shape of `state`: (n, nstate), one row per env id.
        """
        rows = self._rows(env_ids)
        state = np.asarray(state, dtype=np.float64)
        expected = (len(np.arange(self.num_envs)[rows]), self.nstate)
        if state.shape != expected:
            raise ValueError(f"state must have shape (n, nstate) = {expected}, got {state.shape}")
        self._batch.state[rows] = state
        ids = None if isinstance(rows, slice) else np.sort(rows)
        self._batch.warning[rows] = 0
        self._clear(ids)
        self.forward(ids)

    # ------------------------------------------------------------------ health

    def unstable(self) -> np.ndarray:
        """Which environments went wrong since their last reset. Shape: (num_envs,), bool.

        True where an engine error stopped the environment, where one of `UNSTABLE_WARNINGS` was
        raised (MuJoCo has then already reset it to the model defaults, or dropped contacts or
        controls), or where qpos, qvel or qacc holds NaN, Inf or a magnitude above mjMAXVAL now.
        """
        bad = self._failed.copy()
        bad |= (self._batch.warning[:, _UNSTABLE_IDS, 1] > 0).any(axis=1)
        for name in ("qpos", "qvel", "qacc"):
            # the negated comparison also catches NaN
            bad |= ~(np.abs(self._arrays[name]) <= mujoco.mjMAXVAL).all(axis=1)
        return bad

    def warning_counts(self) -> np.ndarray:
        """How often each mjtWarning was raised since the last reset. Shape: (num_envs, mjNWARNING), int."""
        return self._batch.warning[:, :, 1].copy()

    def error(self, env: int) -> str:
        """Message of the engine error recorded for environment `env` since its last reset, or ''."""
        return self._errors.get(int(env), "")

    def contacts(self, env: int) -> list[Contact]:
        """The full contact list of one environment at its current state. Slow: debugging only.

        Runs mj_forward on a copy of the environment (its model and state); the batch is untouched.
        """
        model = self._scratch_model(env)
        data = self._batch.get_data(env)
        mujoco.mj_forward(model, data)
        return contact_list(model, data)

    # ------------------------------------------------------------------ single-env views

    def get_model(self, env: int, out: mujoco.MjModel | None = None) -> mujoco.MjModel:
        """Environment `env`'s model (with its per-env parameters), for rendering or mj_ calls.

        A new copy, or written into `out` (a model of the same sizes, e.g. an earlier result), which
        avoids copying meshes and textures again.
        """
        return self._batch.get_model(env, out)

    def get_data(self, env: int, forward: bool = True, out: mujoco.MjData | None = None) -> mujoco.MjData:
        """Environment `env`'s state in a new MjData (or in `out`); with `forward`, after mj_forward."""
        data = self._batch.get_data(env, out)
        if forward:
            mujoco.mj_forward(self._scratch_model(env), data)
        return data

    # ------------------------------------------------------------------ internals

    def _call(self, run: Callable[[], None]) -> None:
        try:
            run()
        except mujoco.batch.SimulationError as err:
            if self._raise_errors:
                raise
            for env in err.ids:
                self._failed[env] = True
                self._errors[int(env)] = self._batch.error(int(env))
        self._called = True

    def _clear(self, ids: np.ndarray | None) -> None:
        if ids is None:
            self._failed[:] = False
            self._errors.clear()
            return
        self._failed[ids] = False
        for env in ids:
            self._errors.pop(int(env), None)

    def _ids(self, env_ids: EnvIds) -> np.ndarray | None:
        """Sorted unique int32 ids for the batch's calls, from ids or a boolean mask; None for all."""
        if env_ids is None:
            return None
        ids = np.asarray(env_ids)
        if ids.dtype == bool:
            if ids.shape != (self.num_envs,):
                raise ValueError(f"a boolean env mask must have shape ({self.num_envs},), got {ids.shape}")
            return np.flatnonzero(ids).astype(np.int32)
        ids = np.unique(ids.reshape(-1))
        if ids.size and not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"env ids must be integers, got {ids.dtype}")
        if ids.size and (ids[0] < 0 or ids[-1] >= self.num_envs):
            raise ValueError(f"env ids must be in [0, {self.num_envs}), got {ids[0]}..{ids[-1]}")
        return ids.astype(np.int32)

    def _rows(self, env_ids: EnvIds) -> slice | np.ndarray:
        """Row selector that keeps the caller's order (for states passed in and out)."""
        if env_ids is None:
            return slice(None)
        ids = np.asarray(env_ids)
        if ids.dtype == bool:
            return self._ids(ids)
        ids = ids.reshape(-1).astype(np.int64)
        if len(np.unique(ids)) != len(ids):
            raise ValueError("env ids must be unique")
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise ValueError(f"env ids must be in [0, {self.num_envs})")
        return ids

    def _scratch_model(self, env: int) -> mujoco.MjModel:
        """A cached model holding environment `env`'s parameters, for one-off single-env calls."""
        if self._scratch is None:
            self._scratch = copy.copy(self.model)
        return self._batch.get_model(env, self._scratch)

    def __repr__(self) -> str:
        return (
            f"BatchedSim(num_envs={self.num_envs}, num_threads={self.num_threads}, nq={self.model.nq}, "
            f"nv={self.model.nv}, nu={self.model.nu}, persistent={self.persistent})"
        )
