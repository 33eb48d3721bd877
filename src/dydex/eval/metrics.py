"""Episode metrics: hit and success (paper §IV), failure counts, and human-likeness of a throw.

Hit and success of one episode of T control steps, from its per-step flags (after each step):

    hit     = the catcher's hand touched the object at some step,
    success = the episode ran to the time-out (no failure) and, at its last step, the catcher's hand
              touches the object and the thrower's hand does not (caught and held, not handed back).

Human-likeness of a throw (the paper claims it, these measure it), over the throw window: from
the start of the episode to the first contact of the catcher's hand with the object (the whole
episode when it never comes):

    jerk_rms     RMS over time and the 7 arm joints of d^3 q / dt^3 (rad/s^3), third differences of
                 the thrower's arm joint positions at the control rate,
    apex         highest point of the object's free flight above its height at release (m),
                 release = the last step the thrower's hand touched the object,
    curvature    median curvature |v x a| / |v|^3 of the object's path in free flight (1/m),
    kl_human     mean over the throw window of KL(pi* || pi_throw) per step (nats), the
                 regulariser of Eq. 12-13 (computed by the evaluator, which holds both policies).

A flight shorter than 3 states has no curvature and an episode shorter than 4 steps no jerk: NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dydex.envs.handover import FAILURES, success_mask


@dataclass
class Outcome:
    """What one finished episode counts as."""

    object: str
    """Catalogue name of the thrown object."""
    hit: bool
    """The catcher's hand touched the object."""
    success: bool
    """Caught and held at the time-out."""
    length: int
    """Control steps."""
    failures: tuple[str, ...] = ()
    """The failure conditions met at the last step (several can hold at once)."""
    human: dict[str, float] = field(default_factory=dict)
    """Human-likeness figures of the throw (see the module doc), if measured."""
    path: np.ndarray | None = None
    """Object position before each step and after the last (m), if kept. Shape: (T + 1, 3)."""
    target: np.ndarray | None = None
    """p_target (m), if kept. Shape: (3,)."""
    release: int | None = None
    """State index at which the object left the thrower's hand (`release_step`); None when the
    thrower still held it at the last step and the catcher never touched it (not thrown)."""


def episode_outcome(
    object_name: str,
    catcher_contact: np.ndarray,
    thrower_contact: np.ndarray,
    max_length: int,
    failures: tuple[str, ...] = (),
) -> Outcome:
    """Hit and success of one episode from its per-step contact flags (Shape: (T,) bool each).

    `failures`: the failure conditions that ended it (empty for a time-out). An episode that ended
    before `max_length` steps with no failure named (the simulation diverged) is not a success.
    """
    catcher_contact = np.asarray(catcher_contact, dtype=bool)
    thrower_contact = np.asarray(thrower_contact, dtype=bool)
    if (
        catcher_contact.ndim != 1
        or catcher_contact.shape != thrower_contact.shape
        or catcher_contact.size == 0
    ):
        raise ValueError(
            "catcher_contact and thrower_contact must be equal-length 1-D arrays of at least one step, "
            f"got shapes {catcher_contact.shape} and {thrower_contact.shape}"
        )
    unknown = set(failures) - set(FAILURES)
    if unknown:
        raise ValueError(f"failures must be among {FAILURES}, got {sorted(unknown)}")
    length = catcher_contact.size
    truncated = length >= max_length and not failures
    success = bool(success_mask(np.array([truncated]), catcher_contact[-1:], thrower_contact[-1:])[0])
    return Outcome(object_name, bool(catcher_contact.any()), success, length, tuple(failures))


def summarise(outcomes: list[Outcome], objects: list[str] | None = None) -> dict:
    """Per-object table: episodes, hit rate, success rate, failure counts, mean human-likeness
    figures; and "average": the unweighted mean of the per-object rates and human-likeness figures
    (the paper's avg.), with `episodes` and `failures` the totals over the objects."""
    objects = objects or sorted({o.object for o in outcomes})
    table: dict = {}
    for name in objects:
        mine = [o for o in outcomes if o.object == name]
        if not mine:
            raise ValueError(f"no episodes of object {name!r}")
        row = {
            "episodes": len(mine),
            "hit_rate": float(np.mean([o.hit for o in mine])),
            "success_rate": float(np.mean([o.success for o in mine])),
            "failures": {f: sum(f in o.failures for o in mine) for f in FAILURES},
        }
        keys = sorted({k for o in mine for k in o.human})
        if keys:
            row["human"] = {k: _nanmean([o.human.get(k, np.nan) for o in mine]) for k in keys}
        table[name] = row
    table["average"] = {
        "episodes": sum(table[n]["episodes"] for n in objects),
        "hit_rate": float(np.mean([table[n]["hit_rate"] for n in objects])),
        "success_rate": float(np.mean([table[n]["success_rate"] for n in objects])),
        "failures": {f: sum(table[n]["failures"][f] for n in objects) for f in FAILURES},
    }
    keys = sorted({k for n in objects for k in table[n].get("human", {})})
    if keys:
        table["average"]["human"] = {
            k: _nanmean([table[n].get("human", {}).get(k, np.nan) for n in objects]) for k in keys
        }
    return table


def _nanmean(values: list[float]) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.nanmean(a)) if np.isfinite(a).any() else float("nan")


# ---------------------------------------------------------------------------- human-likeness


def throw_window(catcher_contact: np.ndarray) -> int:
    """Steps in the throw window: up to (not including) the first catcher contact, else all."""
    touched = np.flatnonzero(np.asarray(catcher_contact, dtype=bool))
    return int(touched[0]) if touched.size else len(catcher_contact)


def release_step(catcher_contact: np.ndarray, thrower_contact: np.ndarray) -> int:
    """The state index at which the object leaves the thrower's hand: the step after the last one in
    the throw window at which the thrower touched it (state k + 1 follows step k); 0 if it never
    did. Shapes: (T,) bool each."""
    held = np.flatnonzero(np.asarray(thrower_contact, dtype=bool)[: throw_window(catcher_contact)])
    return int(held[-1]) + 1 if held.size else 0


def jerk_rms(q: np.ndarray, dt: float) -> float:
    """RMS jerk (rad/s^3) of joint positions sampled every `dt` s. q Shape: (T, n_joints)."""
    q = np.asarray(q, dtype=float)
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if q.ndim != 2:
        raise ValueError(f"q must be (T, n_joints), got shape {q.shape}")
    if len(q) < 4:
        return float("nan")
    jerk = np.diff(q, n=3, axis=0) / dt**3
    return float(np.sqrt(np.mean(jerk**2)))


def flight_apex(p_obj: np.ndarray, release: int, end: int) -> float:
    """Highest object height over states release..end above its height at release (m)."""
    p_obj = np.asarray(p_obj, dtype=float)
    if not 0 <= release <= end < len(p_obj):
        raise ValueError(f"need 0 <= release <= end < {len(p_obj)}, got release={release}, end={end}")
    z = p_obj[release : end + 1, 2]
    return float(z.max() - z[0])


def path_curvature(p: np.ndarray, dt: float) -> float:
    """Median curvature |v x a| / |v|^3 (1/m) of a path sampled every `dt` s. p Shape: (T, 3)."""
    p = np.asarray(p, dtype=float)
    if len(p) < 3:
        return float("nan")
    v = np.gradient(p, dt, axis=0)
    a = np.gradient(v, dt, axis=0)
    speed = np.linalg.norm(v, axis=1)
    ok = speed > 1e-6
    if not ok.any():
        return float("nan")
    kappa = np.linalg.norm(np.cross(v[ok], a[ok]), axis=1) / speed[ok] ** 3
    return float(np.median(kappa))


def throw_figures(
    q_arm: np.ndarray,
    p_obj: np.ndarray,
    catcher_contact: np.ndarray,
    thrower_contact: np.ndarray,
    dt: float,
) -> dict[str, float]:
    """jerk_rms, apex and curvature of one episode's throw (see the module doc).

    Args:
        q_arm: thrower arm joint positions before each step, Shape: (T, 7).
        p_obj: object position before each step and after the last, Shape: (T + 1, 3).
        catcher_contact, thrower_contact: contact flags after each step, Shape: (T,).
        dt: control period (s).
    """
    window = throw_window(catcher_contact)
    release = release_step(catcher_contact, thrower_contact)
    end = window  # the state after the last step of the window
    figures = {"jerk_rms": jerk_rms(q_arm[: max(window, 1)], dt)}
    if release < end:
        figures["apex"] = flight_apex(p_obj, release, end)
        figures["curvature"] = path_curvature(p_obj[release : end + 1], dt)
    else:  # never released within the window: no flight
        figures["apex"] = float("nan")
        figures["curvature"] = float("nan")
    return figures
