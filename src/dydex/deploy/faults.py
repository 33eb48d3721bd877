"""Faults injected between the simulated robot's sensors and the runtime (`dydex deploy sim --faults`).

Each fault starts `start_s` into every episode (a throw is under way by then) and alters what the
runtime is given, never the physics, except `heavy_object`, which changes the world:

    drop_frames     each frame is lost (None) with probability `drop_prob`, from start_s on
    freeze_frame    for `freeze_s` the camera re-delivers the frame captured at start_s (its stamp too)
    latency_spike   every `spike_every_s` one step's frame and joint reading arrive `spike_s` late
                    (the packet of round(spike_s / dt) steps before, with its capture times)
    nan_joint       for `nan_steps` steps the thrower's first joint reads NaN
    heavy_object    the object's mass is `heavy_mass` kg in every episode (training: at most the
                    randomisation's upper bound, 0.5 kg by default)
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

FAULTS = ("drop_frames", "freeze_frame", "latency_spike", "nan_joint", "heavy_object")


@dataclass(frozen=True)
class FaultConfig:
    """Sizes of the injected faults (module doc)."""

    start_s: float = 0.25
    """When, into each episode, a fault begins (s)."""
    drop_prob: float = 0.2
    """drop_frames: probability that a frame is lost."""
    freeze_s: float = 0.1
    """freeze_frame: how long the frame stays frozen (s)."""
    spike_s: float = 0.03
    """latency_spike: extra delay of the delayed packet (s)."""
    spike_every_s: float = 0.25
    """latency_spike: time between spikes (s)."""
    nan_steps: int = 1
    """nan_joint: control steps with a NaN joint reading."""
    heavy_mass: float = 1.0
    """heavy_object: the object's mass (kg)."""

    def __post_init__(self) -> None:
        for name in ("start_s", "freeze_s", "spike_s", "spike_every_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"FaultConfig.{name} must be >= 0 s, got {getattr(self, name)}")
        if not 0.0 <= self.drop_prob <= 1.0:
            raise ValueError(f"FaultConfig.drop_prob must be in [0, 1], got {self.drop_prob}")
        if self.nan_steps < 0:
            raise ValueError(f"FaultConfig.nan_steps must be >= 0, got {self.nan_steps}")
        if not self.heavy_mass > 0:
            raise ValueError(f"FaultConfig.heavy_mass must be > 0 kg, got {self.heavy_mass}")


def check_faults(names: tuple[str, ...]) -> None:
    unknown = [n for n in names if n not in ("none", *FAULTS)]
    if unknown:
        raise ValueError(f"DeploySimConfig.faults must be among {('none', *FAULTS)}, got {unknown}")


@dataclass
class Packet:
    """What one robot's sensors hand the runtime on one step."""

    frame: np.ndarray | None
    q: dict[str, np.ndarray]
    frame_time: float | None
    joint_time: float


class FaultInjector:
    """Alters one robot's sensor packets for fault `kind` ("none" passes them through).

    Args:
        kind: "none" or one of FAULTS.
        cfg: fault sizes.
        dt: control period (s).
        rng: generator of the random drops (its own, so the env's draws stay those of eval).
    """

    def __init__(self, kind: str, cfg: FaultConfig, dt: float, rng: np.random.Generator) -> None:
        check_faults((kind,))
        self.kind, self.cfg, self.dt, self.rng = kind, cfg, dt, rng
        self.delay = max(1, int(round(cfg.spike_s / dt)))
        self.past: deque[Packet] = deque(maxlen=self.delay + 1)
        self.frozen: Packet | None = None
        self.injected = 0
        """Steps this injector altered."""

    def reset(self) -> None:
        self.past.clear()
        self.frozen = None

    def __call__(self, packet: Packet, step: int) -> Packet:
        """The packet the runtime sees at control step `step` of the episode."""
        self.past.append(packet)
        cfg, kind = self.cfg, self.kind
        start = int(round(cfg.start_s / self.dt))
        if kind in ("none", "heavy_object") or step < start:
            return packet
        out = packet
        if kind == "drop_frames" and self.rng.random() < cfg.drop_prob:
            out = Packet(None, packet.q, None, packet.joint_time)
        elif kind == "freeze_frame" and step < start + int(round(cfg.freeze_s / self.dt)):
            self.frozen = self.frozen or packet
            out = Packet(self.frozen.frame, packet.q, self.frozen.frame_time, packet.joint_time)
        elif kind == "latency_spike":
            every = max(1, int(round(cfg.spike_every_s / self.dt)))
            if (step - start) % every == 0 and len(self.past) > self.delay:
                out = self.past[0]
        elif kind == "nan_joint" and step < start + cfg.nan_steps:
            q = {a: v.copy() for a, v in packet.q.items()}
            first = next(iter(q))
            q[first][0] = np.nan
            out = Packet(packet.frame, q, packet.frame_time, packet.joint_time)
        self.injected += out is not packet
        return out
