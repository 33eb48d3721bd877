"""Batched simulation: many copies of one MuJoCo model stepped together, with contact sensors.

`SimBackend` (`dydex.sim.backend`) is the contract an env relies on; `BatchedSim` (CPU) implements it.
"""

from dydex.sim.backend import SimBackend, make_backend, register_backend, step_reproduces
from dydex.sim.batched import (
    DEFAULT_BIND,
    STATE_SPEC,
    UNSTABLE_WARNINGS,
    BatchedSim,
)
from dydex.sim.contacts import (
    CONTACT_FIELDS,
    CONTACT_REDUCE,
    Contact,
    ContactSensorLayout,
    add_contact_sensor,
    contact_list,
    contact_sensor_layout,
)

__all__ = [
    "CONTACT_FIELDS",
    "CONTACT_REDUCE",
    "DEFAULT_BIND",
    "STATE_SPEC",
    "UNSTABLE_WARNINGS",
    "BatchedSim",
    "Contact",
    "ContactSensorLayout",
    "SimBackend",
    "add_contact_sensor",
    "contact_list",
    "contact_sensor_layout",
    "make_backend",
    "register_backend",
    "step_reproduces",
]
