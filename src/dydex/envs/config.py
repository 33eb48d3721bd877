"""Configuration of the handover environment: one dataclass per component, validated on creation."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from dydex.envs.features import FEATURE_SOURCES, is_import_path
from dydex.envs.layout import check_agents
from dydex.envs.rewards import RewardConfig

MAX_OBJECT_RADIUS = 0.25
"""Largest bounding radius (m) of a user object. The hands span about 0.2 m and the catalogue's
largest object, the bottle, has 0.104 m; a 2 m sphere swallows the robot's head camera, so every
episode ends at its first step (out of view)."""
_OBJECT_FILE_SUFFIXES = (".yaml", ".yml", ".json")


def _check_range(owner: str, name: str, value: tuple[float, float]) -> None:
    if len(value) != 2:
        raise ValueError(f"{owner}.{name} must be a (low, high) pair, got {value}")
    lo, hi = value
    if lo > hi:
        raise ValueError(f"{owner}.{name} must have low <= high, got ({lo}, {hi})")


@dataclass(frozen=True)
class RandomizationConfig:
    """Domain randomisation, paper Table "Randomization Parameters". Each term can be switched off.

    Ranges are uniform U(low, high); noise terms are Gaussian standard deviations.
    """

    enabled: bool = True
    """Master switch: False turns every term off."""
    object_mass: bool = True
    """Sample the object's mass (inertia scaled with it)."""
    object_mass_range: tuple[float, float] = (0.3, 0.5)
    """kg, sampled for the catalogue's objects (replaces their catalogue mass), the paper's range."""
    user_mass_scale_range: tuple[float, float] = (0.75, 1.25)
    """Factor on a user object's own mass (objects from a user file, split "user"): the mass in the
    file is the centre of its randomisation. The default is the paper's relative spread (0.4 kg
    +- 25 %)."""
    object_color: bool = True
    """Sample the object's RGB colour uniformly in [0, 1]^3."""
    joint_stiffness: bool = True
    """Scale the position servos' stiffness (kp of the hand actuators)."""
    joint_stiffness_range: tuple[float, float] = (0.75, 1.5)
    """Scale factor."""
    joint_damping: bool = True
    """Scale the joints' damping: passive dof damping and the velocity servos' gain kv."""
    joint_damping_range: tuple[float, float] = (0.75, 1.5)
    """Scale factor."""
    restitution: bool = True
    """Offset the coefficient of restitution of the object's contacts."""
    restitution_base: float = 0.0
    """Nominal restitution the offset is added to (see `randomization.restitution_to_dampratio`)."""
    restitution_range: tuple[float, float] = (-0.04, 0.04)
    """Additive offset."""
    friction: bool = True
    """Offset the sliding friction of the object and the hands."""
    friction_range: tuple[float, float] = (-0.04, 0.04)
    """Additive offset."""
    obs_noise_std: float = 0.02
    """Per-step additive observation noise, N(0, std)."""
    obs_noise_parts: tuple[str, ...] = ()
    """Observation parts ("agent.part", e.g. "catcher.tau_f") that get the per-step noise; empty:
    every part (the table). The frames "q_prev" are the observed q of earlier steps, noisy when
    "agent.q" is. For measuring which part's noise costs what (`dydex experts mix`)."""
    feature_noise: str = "step"
    """How the noise meets the history of f (`envs.observation_noise`): "step", a fresh draw on every
    frame of tau_f at every step (the table read literally); "frame", one draw per frame, kept while
    the frame ages in the history (as a real feature extractor's error)."""
    obs_bias_std: float = 0.001
    """Per-episode additive observation bias, N(0, std)."""
    action_noise_std: float = 0.002
    """Per-step additive noise on the normalised action, N(0, std)."""
    action_bias_std: float = 0.0001
    """Per-episode additive bias on the normalised action, N(0, std)."""
    background_prob: float = 0.3
    """Probability per episode of additive N(0, background_std) pixel noise on the background (RGB only)."""
    background_std: float = 1.0
    """Std of the background noise, in units of the image's [0, 1] intensity range."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("_range"):
                _check_range("RandomizationConfig", f.name, value)
            elif f.name.endswith("_std") and value < 0:
                raise ValueError(f"RandomizationConfig.{f.name} must be >= 0, got {value}")
        lo, _ = self.object_mass_range
        if lo <= 0:
            raise ValueError(
                f"RandomizationConfig.object_mass_range must be > 0 kg, got {self.object_mass_range}"
            )
        for name in ("joint_stiffness_range", "joint_damping_range", "user_mass_scale_range"):
            if getattr(self, name)[0] <= 0:
                raise ValueError(f"RandomizationConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.restitution_base < 1.0:
            raise ValueError(
                f"RandomizationConfig.restitution_base must be in [0, 1), got {self.restitution_base}"
            )
        if self.feature_noise not in ("step", "frame"):
            raise ValueError(
                f"RandomizationConfig.feature_noise must be 'step' or 'frame', got {self.feature_noise!r}"
            )
        if not 0.0 <= self.background_prob <= 1.0:
            raise ValueError(
                f"RandomizationConfig.background_prob must be in [0, 1], got {self.background_prob}"
            )

    def on(self, term: str) -> bool:
        """Whether a switchable term is active (the master switch and its own)."""
        return self.enabled and bool(getattr(self, term))

    @staticmethod
    def switches() -> tuple[str, ...]:
        """The names of the terms that can be switched off one by one (the boolean fields but
        `enabled`), and "obs_noise" (the per-step observation noise, `obs_noise_std`)."""
        names = tuple(f.name for f in fields(RandomizationConfig) if f.type in (bool, "bool"))
        return ("obs_noise", *(n for n in names if n != "enabled"))

    def without(self, terms: Sequence[str], owner: str = "off") -> RandomizationConfig:
        """A copy with `terms` (of `switches()`) fixed at nominal; an unknown term is a ValueError
        naming `owner` (the field that asked) and the allowed names."""
        allowed = self.switches()
        for term in terms:
            if term not in allowed:
                raise ValueError(f"{owner}: {term!r} is not one of {allowed}")
        changes: dict = {t: False for t in terms if t != "obs_noise"}
        if "obs_noise" in terms:
            changes["obs_noise_std"] = 0.0
        return replace(self, **changes)


@dataclass(frozen=True)
class EnvConfig:
    """The handover Dec-POMDP (paper §III-A)."""

    num_envs: int = 16
    """Number of parallel environments."""
    objects: str = "train"
    """Objects: "train", "unseen", "all", a name, comma-separated names, or a user-object file.
    Env i gets object i mod (number of objects)."""
    num_threads: int = 0
    """Simulation threads (0: one per CPU)."""
    episode_length_s: float = 3.0
    """Episode length in seconds (time-out = truncation)."""
    decimation: int = 2
    """Physics steps per control step: 120 Hz physics, 60 Hz control."""
    feature_source: str = "geometric"
    """Where the visual feature f comes from: "geometric" (no rendering), "none" (zeros), "rgb", or
    another source as "package.module:factory" (a callable of the env returning the source)."""
    sim_backend: str = "mujoco"
    """Simulation backend (`dydex.sim.backend`): "mujoco" (`BatchedSim`, CPU threads), another
    registered name, or "package.module:Class"."""
    history: int = 6
    """Frames of f in the catcher's observation (f_t ... f_{t-5})."""
    thrower_history: int = 1
    """Frames of q_throw in the thrower's observation: 1 is the paper's Eq. 2 (q_t only); h > 1
    appends q_{t-1} ... q_{t-h+1} as observed then (same noise and bias), from which a memoryless
    actor can tell how fast its arm answers its velocity commands (the joint-damping randomisation
    scales the servos' gain). At reset every frame is the first observation."""
    catcher_history: int = 1
    """Frames of q_catch in the catcher's observation, as `thrower_history` for the thrower: 1 is the
    paper's Eq. 3; h > 1 appends q_{t-1} ... q_{t-h+1} as observed then."""
    averaged: tuple[str, ...] = ()
    """Observation parts ("agent.part", e.g. "thrower.p_target", "catcher.tau_f") whose running
    average over the episode's observed values is appended to that agent's observation as
    "<part>_avg" (`envs.averages`); empty: none (the paper's Eq. 2-3)."""
    command_obs: tuple[str, ...] = ()
    """Agents whose observation ends in "arm_cmd": the arm command the env applied on the previous
    step, after `action_filter` (normalised; zeros at a reset), without noise or bias: the
    controller's own value, which a filtered agent's next command acts through. Empty: none (the
    paper's Eq. 2-3)."""
    average_weight: float = 0.1
    """w of the running averages, m_t = w o_t + (1 - w) m_{t-1}: in (0, 1]."""
    average_trend: float = 0.0
    """b of the averages' trend, in [0, 1): 0 keeps them running averages; b > 0 makes each an
    alpha-beta tracker with gains (w, b) and appends its per-step velocity "<part>_vel"
    (`envs.averages`)."""
    target_low: tuple[float, float, float] = (0.38, 0.12, 1.20)
    """Lower corner of the box p_target is sampled from (world, metres), in front of the catcher's palm."""
    target_high: tuple[float, float, float] = (0.48, 0.22, 1.30)
    """Upper corner of that box."""
    joint_noise: float = 0.02
    """Half-width (radians) of the uniform noise on the catcher's arm joints at reset (the thrower's
    gets a tenth of it, so that its grasp stays intact)."""
    action_filter: tuple[float, float] = (1.0, 1.0)
    """Per agent (thrower, catcher): the weight of the new arm joint-velocity target in a
    first-order low-pass filter of that agent's arm commands, cmd_t = w a_t + (1 - w) cmd_{t-1}
    (1: no filter, the paper's Eq. 1 as it stands). With velocity servos, white exploration noise
    on the targets shakes the arm (sigma 0.05 at 60 Hz is +-0.4 rad/s per step at the shoulder) and
    a held object falls out. Hand targets are not filtered."""
    catch_start_prob: float = 0.0
    """Training curriculum (not the paper's task): the share of episodes that start with the object
    resting in the catcher's palm instead of the thrower's (the grasp keyframe mirrored), so that
    the catcher meets "hold it" states early. Such episodes are flagged in `info["catch_start"]`
    and left out of the trainer's hit and success rates. 0 for evaluation."""
    min_object_height: float = 0.1
    """Failure: object below this height (m)."""
    max_target_distance: float = 0.4
    """Failure: catcher palm farther than this from p_target (m)."""
    min_palm_distance: float = 0.1
    """Failure: palms closer than this (m)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights (Eq. 10)."""
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    """Domain randomisation."""

    def __post_init__(self) -> None:
        if self.num_envs < 1:
            raise ValueError(f"EnvConfig.num_envs must be >= 1, got {self.num_envs}")
        if len(self.action_filter) != 2 or not all(0.0 < w <= 1.0 for w in self.action_filter):
            raise ValueError(
                "EnvConfig.action_filter must be two weights (thrower, catcher) in (0, 1], "
                f"got {self.action_filter}"
            )
        if not 0.0 <= self.catch_start_prob <= 1.0:
            raise ValueError(f"EnvConfig.catch_start_prob must be in [0, 1], got {self.catch_start_prob}")
        if self.num_threads < 0:
            raise ValueError(f"EnvConfig.num_threads must be >= 0, got {self.num_threads}")
        if not self.episode_length_s > 0:
            raise ValueError(f"EnvConfig.episode_length_s must be > 0 s, got {self.episode_length_s}")
        if self.decimation < 1:
            raise ValueError(f"EnvConfig.decimation must be >= 1, got {self.decimation}")
        if self.feature_source not in FEATURE_SOURCES and not is_import_path(self.feature_source):
            raise ValueError(
                f"EnvConfig.feature_source must be one of {FEATURE_SOURCES} or 'package.module:factory', "
                f"got {self.feature_source!r}"
            )
        if not self.sim_backend:
            raise ValueError("EnvConfig.sim_backend must name a backend, got ''")
        if self.history < 1:
            raise ValueError(f"EnvConfig.history must be >= 1, got {self.history}")
        if not 0.0 < self.average_weight <= 1.0:
            raise ValueError(f"EnvConfig.average_weight must be in (0, 1], got {self.average_weight}")
        if not 0.0 <= self.average_trend < 1.0:
            raise ValueError(f"EnvConfig.average_trend must be in [0, 1), got {self.average_trend}")
        check_agents("EnvConfig.command_obs", self.command_obs)
        for name in ("thrower_history", "catcher_history"):
            if not 1 <= getattr(self, name) <= 16:
                raise ValueError(f"EnvConfig.{name} must be in [1, 16], got {getattr(self, name)}")
        for lo, hi in zip(self.target_low, self.target_high, strict=True):
            if lo > hi:
                raise ValueError(
                    f"EnvConfig.target_low must be <= target_high, got {self.target_low} > {self.target_high}"
                )
        for name in ("joint_noise", "min_object_height", "max_target_distance", "min_palm_distance"):
            if getattr(self, name) < 0:
                raise ValueError(f"EnvConfig.{name} must be >= 0, got {getattr(self, name)}")
        check_user_objects(self.objects)


def check_user_objects(selection: str | Sequence) -> None:
    """Refuse user objects (from the object files in an `EnvConfig.objects` selection) that the
    task cannot use: one named like a catalogue object, which it would stand in for under that
    name in every table, video and scripted throw; one larger than MAX_OBJECT_RADIUS. Raises
    ObjectSpecError (a ValueError) naming the file, the object and what is allowed."""
    from dydex.assets.objects import CATALOGUE, ObjectSpecError, load_object_file

    items = selection.split(",") if isinstance(selection, str) else list(selection)
    for item in items:
        if not isinstance(item, str | Path) or not str(item).strip().lower().endswith(_OBJECT_FILE_SUFFIXES):
            continue
        path = str(item).strip()
        for index, obj in enumerate(load_object_file(path)):
            where = f"{path}: objects[{index}]"
            if obj.name in CATALOGUE:
                raise ObjectSpecError(
                    f"{where}: name {obj.name!r} is a catalogue object's; give your object another name "
                    f"(taken: {', '.join(CATALOGUE)})"
                )
            radius = obj.bounding_radius()
            if radius > MAX_OBJECT_RADIUS:
                raise ObjectSpecError(
                    f"{where}: object {obj.name!r} is too large for the hands: bounding radius "
                    f"{radius:.3g} m, allowed up to {MAX_OBJECT_RADIUS} m (the catalogue's largest, "
                    "bottle, is 0.104 m)"
                )
