"""The scripted thrower's parameters (`dydex.demos.scripted`, whose module doc describes the throw)."""

from __future__ import annotations

from dataclasses import dataclass

ARM_DOF = 7
HAND_DOF = 6


@dataclass(frozen=True)
class ScriptedThrowerConfig:
    """The scripted human-like thrower. (low, high) ranges are sampled uniformly, per throw."""

    reaction_delay: tuple[float, float] = (0.10, 0.30)
    """Seconds the arm rests in the grasp pose before the wind-up starts."""
    windup_duration: tuple[float, float] = (0.45, 0.65)
    """Seconds of the minimum-jerk back-swing."""
    swing_duration: tuple[float, float] = (0.24, 0.30)
    """Seconds of the forward swing, from rest at the bottom of the back-swing to the plateau. A
    slower swing accelerates the object less hard, so a long one (sugar box, bottle) leaves the
    palm without tumbling: with the privileged catcher, (0.18, 0.24) s gave 92 % success on the
    unseen objects, (0.24, 0.30) s 95 % (docs/experts.md)."""
    flight_time: tuple[float, float] = (0.30, 0.36)
    """Seconds from release to the object's centre passing p_target (apex 7-16 cm above the
    release). Longer, higher arcs need a faster swing that the palm holds the object through
    less well (docs/demos.md: 0.38-0.45 s gave 86 % within 5 cm, 0.42-0.50 s 47 %)."""
    windup_start_speed: float = 0.0
    """The wind-up's initial joint velocity, as a share of its mean one (0: from rest, minimum
    jerk). A policy without a clock that imitates a start from rest stays at rest (zero velocity
    is what it sees demonstrated there); a start at speed (1.0) can be imitated from the state."""
    windup_offset: tuple[float, float, float] = (0.0, 0.0, -0.08)
    """Back-swing: displacement of the hand from the grasp pose, world frame, metres (a dip)."""
    amplitude: tuple[float, float] = (0.75, 1.25)
    """Scale of `windup_offset` per throw (trial-to-trial variability of the movement's extent)."""
    release_plateau: int = 2
    """Control steps at the constant release joint velocity before the release."""
    release_lead: int = 1
    """Control steps before the release at which the fingers start to open."""
    followthrough_duration: float = 0.30
    """Seconds of the follow-through, from release to rest."""
    followthrough_travel: float = 0.08
    """The follow-through ends at q_r + qdot_r * followthrough_duration * this (joint space): how far
    the hand carries on after the release (0.08: ~4 cm at 1.5 m/s). A person tossing to their own
    other hand stops the tossing hand short, out of the catching hand's way; 1/3 carried the palm
    ~15 cm on toward the catcher, to 0.22-0.25 m from its palm at the catch, and cost the
    privileged pair 14 points on the unseen objects (docs/experts.md)."""
    brake_time: float = 0.02
    """The follow-through's initial deceleration is qdot_r / brake_time (0.02 s: ~8 g at 1.5 m/s)."""
    joint_cost: tuple[float, float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0)
    """Weights W of the release joint-velocity solve, shoulder to wrist: the wrist does less."""
    position_gain: float = 20.0
    """k_p, 1/s: correction of the commanded joint velocity by the joint-position tracking error."""
    open_hand: tuple[float, float, float, float, float, float] = (0.9, 0.0, 0.0, 0.0, 0.0, 0.0)
    """Hand joint targets after release, radians (thumb yaw, thumb pitch, index, middle, ring,
    little): fingers extended, the thumb kept where it is so that it does not sweep the object."""
    aim_at_release: bool = True
    """Re-solve the launch velocity on the last step from where the object really sits in the hand."""
    action_noise: float = 0.0
    """Std of Gaussian noise added to the executed arm action (normalised units) before the
    plateau, while `label` keeps the clean action: demonstrations in the style of DART (Laskey et
    al. 2017) that also show how the thrower recovers from a disturbance, for behaviour cloning.
    The noise is drawn per throw in advance, so rehearsals see the same disturbance."""
    rehearsals: int = 6
    """Most rehearsed throws per real throw: the first measures the plain ballistic aim's miss,
    each further one tries a corrected aim point (0 or 1: the plain ballistic aim is thrown)."""
    aim_tolerance: float = 0.01
    """Metres: stop rehearsing once a rehearsed flight passes this close to p_target."""
    track: str = "time"
    """How the plan is followed: "time", by the episode's clock; "progress", by the clock while the
    arm is within `track_tolerance` of the plan, else from the plan step nearest the arm's angles
    (at most 3 ahead per step, never back): the plan waits for an arm that lags, so DAgger labels
    it with the plan's own motion there, not with a catch-up that a time-free policy cannot know."""
    track_tolerance: float = 0.1
    """Radians (joint-space norm) of tracking error within which "progress" follows the clock (0:
    never, the plan step is always the nearest one)."""
    track_lead: int = 0
    """With "progress", command from this many plan steps past the one followed (the servo's lag)."""
    observed_q: bool = False
    """Read the arm's angles for the position feedback and the plan tracking from the thrower's
    observation (with its per-step noise, as a policy reads them) instead of the simulator's state
    (the default; the release re-aim reads the state either way): the thrower a policy on o* can
    at best imitate (`benchmarks/pi_star_gap.py`)."""

    def __post_init__(self) -> None:
        for name in ("reaction_delay", "windup_duration", "swing_duration", "flight_time", "amplitude"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(
                    f"ScriptedThrowerConfig.{name} must satisfy 0 <= low <= high, got {(lo, hi)}"
                )
        for name in ("windup_duration", "swing_duration", "flight_time"):
            if getattr(self, name)[0] <= 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be > 0 s, got {getattr(self, name)}")
        if not 0.0 <= self.followthrough_travel <= 1.0:
            raise ValueError(
                "ScriptedThrowerConfig.followthrough_travel must be in [0, 1], "
                f"got {self.followthrough_travel}"
            )
        for name in ("followthrough_duration", "brake_time"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be > 0 s, got {getattr(self, name)}")
        if not self.aim_tolerance >= 0:
            raise ValueError(f"ScriptedThrowerConfig.aim_tolerance must be >= 0 m, got {self.aim_tolerance}")
        if self.position_gain < 0:
            raise ValueError(
                f"ScriptedThrowerConfig.position_gain must be >= 0 1/s, got {self.position_gain}"
            )
        for name, size in (("windup_offset", 3), ("joint_cost", ARM_DOF), ("open_hand", HAND_DOF)):
            if len(getattr(self, name)) != size:
                raise ValueError(
                    f"ScriptedThrowerConfig.{name} must have {size} entries, got {getattr(self, name)}"
                )
        if min(self.joint_cost) <= 0:
            raise ValueError(f"ScriptedThrowerConfig.joint_cost must be > 0, got {self.joint_cost}")
        if not self.action_noise >= 0:
            raise ValueError(f"ScriptedThrowerConfig.action_noise must be >= 0, got {self.action_noise}")
        if self.track not in ("time", "progress"):
            raise ValueError(f"ScriptedThrowerConfig.track must be 'time' or 'progress', got {self.track!r}")
        if not self.windup_start_speed >= 0:
            raise ValueError(
                f"ScriptedThrowerConfig.windup_start_speed must be >= 0, got {self.windup_start_speed}"
            )
        if not self.track_tolerance >= 0:
            raise ValueError(
                f"ScriptedThrowerConfig.track_tolerance must be >= 0 rad, got {self.track_tolerance}"
            )
        if self.track_lead < 0:
            raise ValueError(f"ScriptedThrowerConfig.track_lead must be >= 0, got {self.track_lead}")
        for name in ("release_plateau", "release_lead", "rehearsals"):
            if getattr(self, name) < 0:
                raise ValueError(f"ScriptedThrowerConfig.{name} must be >= 0, got {getattr(self, name)}")


def teacher_config() -> ScriptedThrowerConfig:
    """The scripted thrower as a teacher of policies without a clock (pi*, the thrower's actor).

    Its action is a function of the arm's state and the throw's plan: the plan is followed from
    the step nearest the arm ("progress", tolerance 0), the wind-up starts at once and at speed,
    and the throw's timing and extent are fixed at the middle of the default ranges (a policy
    that cannot see a throw's sampled durations can only learn their average). Measured with the
    privileged catcher, randomisation on: 96.7 % success over 180 episodes, against 99.4 % for
    the default, human-variable thrower (docs/results.md).
    """
    return ScriptedThrowerConfig(
        reaction_delay=(0.0, 0.0),
        windup_duration=(0.55, 0.55),
        swing_duration=(0.27, 0.27),
        flight_time=(0.33, 0.33),
        amplitude=(1.0, 1.0),
        windup_start_speed=1.0,
        track="progress",
        track_tolerance=0.0,
    )
