"""How close throws come to p_target: per-episode metrics, batched runs, per-object tables.

Two distances per throw (metres):
    closest: the closest approach of the object's path (its 60 Hz states, as a polyline) to
        p_target, whatever the path met on the way (the brief's measure);
    aimed:   the same along the path up to the object's first contact with the catcher, then along
        the free flight extrapolated from the state before it (`free_flight_closest_approach`).
        The catcher holds still with its palm a few centimetres under p_target, so an object whose
        half-size exceeds that gap lands on the palm before its centre reaches the target: `aimed`
        measures where the throw was going.

Example:
    python -m dydex.demos.evaluate --episodes-per-object 20 --seed 0
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dydex.demos.episodes import Episode, EpisodeTracker
from dydex.demos.scripted import ScriptedThrower, ScriptedThrowerConfig
from dydex.demos.trajectory import closest_approach, free_flight_closest_approach
from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.handover import HandoverEnv

EXTRAPOLATION_S = 0.6
"""Seconds of free flight extrapolated after the first catcher contact."""
THRESHOLDS = (0.05, 0.10)
"""Distances (m) at which throws are counted as passing p_target."""

ThrowerFn = Callable[[HandoverEnv, dict], np.ndarray]
"""A thrower: (env, observations) -> normalised thrower action, Shape: (num_envs, 13)."""


def throw_distances(episode: Episode, physics_dt: float) -> tuple[float, float]:
    """(closest, aimed) distance of one episode's throw to its p_target, metres (see module doc)."""
    target = episode.target[None]
    closest, _, _ = closest_approach(episode.p_obj[:, None], target)
    hits = np.flatnonzero(episode.hit)
    if hits.size == 0 or hits[0] == 0:
        return float(closest[0]), float(closest[0])
    j = int(hits[0]) - 1  # the last state before the catcher touched it
    before, _, _ = closest_approach(episode.p_obj[: j + 1, None], target)
    steps = int(round(EXTRAPOLATION_S / physics_dt))
    flight, _, _ = free_flight_closest_approach(
        episode.p_obj[j][None], episode.v_obj[j][None], target, physics_dt, steps
    )
    return float(closest[0]), float(min(before[0], flight[0]))


def run_episodes(
    env: HandoverEnv,
    thrower: ThrowerFn,
    per_object: int,
    seed: int,
    frame_fn: Callable[[HandoverEnv, dict, np.ndarray], dict] | None = None,
    progress: bool = False,
    on_episode: Callable[[Episode], None] | None = None,
    after_step: Callable[[], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> list[Episode]:
    """Run `thrower` (the catcher holding still) until every object has `per_object` episodes.

    Episodes are kept in the order they finish, the first `per_object` of each object; each gets
    `extras["closest"]` and `extras["aimed"]` (metres). `frame_fn(env, obs, action)`, if given,
    returns the per-step frame to record (see `EpisodeTracker`); `on_episode(episode)` is called
    on each kept episode as it finishes, after which its frames are dropped (to bound memory);
    `after_step()` after every control step; `stop()`, checked whenever an episode finishes, ends
    the run early. Objects no env runs (fewer envs than objects) are not waited for.
    """
    from tqdm import tqdm

    obs = env.reset(seed=seed)
    tracker = EpisodeTracker(env)
    names = [env.objects[k].name for k in sorted(set(env.object_index.tolist()))]
    kept: dict[str, list[Episode]] = {name: [] for name in names}
    total = per_object * len(names)
    bar = tqdm(total=total, desc="episodes", disable=not progress)
    while sum(len(v) for v in kept.values()) < total:
        action = thrower(env, obs)
        if frame_fn is not None:
            tracker.add_frame(frame_fn(env, obs, action))
        obs, _, _, _, info = env.step({"thrower": action, "catcher": env.hold_action()["catcher"]})
        if after_step is not None:
            after_step()
        finished = tracker.after_step(info)
        for episode in finished:
            if len(kept[episode.object]) < per_object:
                closest, aimed = throw_distances(episode, env.physics_dt)
                episode.extras.update(closest=closest, aimed=aimed)
                if on_episode is not None:
                    on_episode(episode)
                    episode.frames = {}
                kept[episode.object].append(episode)
                bar.update(1)
        if finished and stop is not None and stop():
            break
    bar.close()
    return [e for name in names for e in kept[name]]


def human_likeness_hooks(env):
    """`run_episodes` hooks that leave each episode's throw figures (`eval.metrics.throw_figures`:
    jerk_rms, apex, curvature) in `extras["human"]`: a frame of the arm's angles and the thrower's
    touch before every step, whose next frame is the touch after it."""
    from dydex.envs.terminations import hand_touches
    from dydex.eval.metrics import throw_figures

    arm = env.indices["thrower"].arm_qpos

    def frame(env, obs, action) -> dict:
        return {"q_arm": env.gather("qpos")[:, arm], "touch": hand_touches(env, "thrower")}

    def figures(episode) -> None:
        touch_after = np.append(episode.frames["touch"][1:], False)  # the last step's is not recorded
        episode.extras["human"] = throw_figures(
            episode.frames["q_arm"], episode.p_obj, episode.hit[1:], touch_after, env.step_dt
        )

    return frame, figures


def mean_human_likeness(episodes) -> dict[str, float]:
    """Means over episodes of their throw figures (`human_likeness_hooks`), NaNs left out."""
    keys = ("jerk_rms", "apex", "curvature")
    values = {k: [e.extras["human"][k] for e in episodes] for k in keys}
    return {k: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan") for k, v in values.items()}


@dataclass
class ObjectSummary:
    """Throw accuracy of one object."""

    n: int
    """Throws."""
    closest_within: dict[float, float]
    """Threshold (m) -> share of throws whose path passed closer than it."""
    aimed_within: dict[float, float]
    """Threshold (m) -> share of throws whose aimed flight passed closer than it."""
    median_closest: float
    """Median closest approach, metres."""
    median_aimed: float
    """Median aimed distance, metres."""
    hit: float
    """Share of throws the catcher's hand touched."""


def summarize(episodes: list[Episode]) -> dict[str, ObjectSummary]:
    """Per-object fractions within `THRESHOLDS`, medians (m) and hit rate; key "all" pools them."""
    groups: dict[str, list[Episode]] = {}
    for e in episodes:
        groups.setdefault(e.object, []).append(e)
    groups["all"] = list(episodes)
    out = {}
    for name, eps in groups.items():
        closest = np.array([e.extras["closest"] for e in eps])
        aimed = np.array([e.extras["aimed"] for e in eps])
        out[name] = ObjectSummary(
            n=len(eps),
            closest_within={t: float(np.mean(closest < t)) for t in THRESHOLDS},
            aimed_within={t: float(np.mean(aimed < t)) for t in THRESHOLDS},
            median_closest=float(np.median(closest)),
            median_aimed=float(np.median(aimed)),
            hit=float(np.mean([e.hit[-1] for e in eps])),
        )
    return out


def format_table(summary: dict[str, ObjectSummary], title: str = "thrower") -> str:
    """A markdown table of `summarize`'s result."""
    lines = [
        f"| object ({title}) | throws | closest < 5 cm | closest < 10 cm | aimed < 5 cm | aimed < 10 cm "
        "| median closest (cm) | catcher touched |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        label = f"**{name}**" if name == "all" else name
        lines.append(
            f"| {label} | {s.n} | {s.closest_within[0.05]:.0%} | {s.closest_within[0.10]:.0%} | "
            f"{s.aimed_within[0.05]:.0%} | {s.aimed_within[0.10]:.0%} | "
            f"{100 * s.median_closest:.1f} | {s.hit:.0%} |"
        )
    return "\n".join(lines)


def make_env(
    objects: str,
    num_envs: int,
    randomize: bool | RandomizationConfig,
    num_threads: int,
    seed: int,
    episode_length_s: float = 3.0,
    action_filter: float = 1.0,
) -> HandoverEnv:
    """The env demonstrations are recorded and throws measured in (the catcher holds still).
    `randomize`: the default randomisation on or off, or a `RandomizationConfig` of its own;
    `action_filter`: the thrower's weight in `EnvConfig.action_filter` (1: no filter)."""
    if isinstance(randomize, RandomizationConfig):
        randomization = randomize
    else:
        randomization = RandomizationConfig() if randomize else RandomizationConfig(enabled=False)
    cfg = EnvConfig(
        num_envs=num_envs,
        objects=objects,
        num_threads=num_threads,
        randomization=randomization,
        episode_length_s=episode_length_s,
        action_filter=(action_filter, 1.0),
    )
    return HandoverEnv(cfg, seed=seed)


def scripted_thrower_fn(env: HandoverEnv, cfg: ScriptedThrowerConfig, seed: int) -> ThrowerFn:
    """The scripted thrower as a `ThrowerFn`."""
    thrower = ScriptedThrower(env, cfg, seed=seed)
    return lambda env, obs: thrower.act()


@dataclass
class MeasureConfig:
    """Measure the scripted thrower: how often its throws pass within 5 / 10 cm of p_target."""

    objects: str = "train"
    """Objects to throw ("train", "unseen", names, ...)."""
    episodes_per_object: int = 20
    """Throws measured per object."""
    num_envs: int = 18
    """Parallel envs (a multiple of the number of objects keeps the load even)."""
    seed: int = 0
    """Seed of the env (targets) and of the thrower's variability."""
    randomize: bool = False
    """Domain randomisation on (the brief's measure is without)."""
    num_threads: int = 0
    """Simulation threads (0: one per CPU)."""
    thrower: ScriptedThrowerConfig = field(default_factory=ScriptedThrowerConfig)
    """The scripted thrower."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"MeasureConfig.seed must be >= 0, got {self.seed}")
        if self.episodes_per_object < 1:
            raise ValueError(
                f"MeasureConfig.episodes_per_object must be >= 1, got {self.episodes_per_object}"
            )
        if self.num_envs < 1:
            raise ValueError(f"MeasureConfig.num_envs must be >= 1, got {self.num_envs}")


def measure(cfg: MeasureConfig) -> str:
    """Run the measurement and return its markdown table."""
    env = make_env(cfg.objects, cfg.num_envs, cfg.randomize, cfg.num_threads, cfg.seed)
    episodes = run_episodes(
        env, scripted_thrower_fn(env, cfg.thrower, cfg.seed), cfg.episodes_per_object, cfg.seed, progress=True
    )
    return format_table(summarize(episodes), "scripted")


if __name__ == "__main__":
    import tyro

    print(measure(tyro.cli(MeasureConfig)))
