"""Privileged experts: a scripted thrower and catcher that read the true simulation state.

They are baselines (the ceiling a learned policy is compared with on the same seeds) and teachers
(DAgger labels), never a stand-in for a learned policy. One interface: `act(state) -> actions`,
`state` a `dydex.envs.privileged.PrivilegedState`.
"""

from dydex.experts.catcher import ScriptedCatcher, ScriptedCatcherConfig, crossing
from dydex.experts.pair import ExpertPair, ThrowerExpert

__all__ = ["ExpertPair", "ScriptedCatcher", "ScriptedCatcherConfig", "ThrowerExpert", "crossing"]
