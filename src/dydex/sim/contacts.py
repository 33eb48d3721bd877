"""Contact sensors: fixed-size, batched contact queries computed inside MuJoCo's pipeline.

The contact list (`mjData.contact`) has a variable length per simulation, so reading it for many
simulations needs a Python loop. A contact sensor (`mjSENS_CONTACT`) instead matches contacts
against criteria chosen at model-build time and writes a fixed-size block of `sensordata`, which
the batch copies out for every simulation at once.

A sensor's block is `num` slots of the requested data fields, in MuJoCo's fixed field order
(found, force, torque, dist, pos, normal, tangent, linvel, angvel). Empty slots are all zeros;
`found` in a filled slot holds the number of matching contacts (which may exceed `num`).

Frames: force, torque, linvel and angvel are in the contact frame (x along the normal, which
points from side 1 to side 2); pos, normal and tangent are in the world frame. Units: N, N m, m,
m/s, rad/s.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

# Field name -> (bit index in the sensor's data spec = mjtConDataField, number of scalars).
CONTACT_FIELDS: dict[str, tuple[int, int]] = {
    "found": (int(mujoco.mjtConDataField.mjCONDATA_FOUND), 1),
    "force": (int(mujoco.mjtConDataField.mjCONDATA_FORCE), 3),
    "torque": (int(mujoco.mjtConDataField.mjCONDATA_TORQUE), 3),
    "dist": (int(mujoco.mjtConDataField.mjCONDATA_DIST), 1),
    "pos": (int(mujoco.mjtConDataField.mjCONDATA_POS), 3),
    "normal": (int(mujoco.mjtConDataField.mjCONDATA_NORMAL), 3),
    "tangent": (int(mujoco.mjtConDataField.mjCONDATA_TANGENT), 3),
    "linvel": (int(mujoco.mjtConDataField.mjCONDATA_LINVEL), 3),
    "angvel": (int(mujoco.mjtConDataField.mjCONDATA_ANGVEL), 3),
}

# Reduction criterion name -> the value MuJoCo stores in intprm[1].
CONTACT_REDUCE: dict[str, int] = {"none": 0, "mindist": 1, "maxforce": 2, "netforce": 3}


def add_contact_sensor(
    spec: mujoco.MjSpec,
    name: str,
    *,
    geom1: str | None = None,
    body1: str | None = None,
    subtree1: str | None = None,
    site: str | None = None,
    geom2: str | None = None,
    body2: str | None = None,
    subtree2: str | None = None,
    data: Iterable[str] = ("found",),
    num: int = 1,
    reduce: str = "none",
) -> mujoco.MjsSensor:
    """Add a contact sensor to `spec`; equivalent to `<sensor><contact .../></sensor>`.

    At most one of geom1/body1/subtree1/site and one of geom2/body2/subtree2 may be given (MuJoCo
    stores one object per side); criteria are intersected and none matches every contact. A
    subtree matches the body and all its descendants; `site` matches contacts whose position lies
    inside the site's volume. The normal (and the sign of force) points from side 1 to side 2.

    Args:
        spec: the model spec to edit, before compilation.
        name: sensor name, used by `BatchedSim.sensor` / `contact_found` / `contact_force`.
        data: fields per slot, any order (stored in MuJoCo's order), from `CONTACT_FIELDS`.
        num: number of slots (contacts reported).
        reduce: which contacts fill the slots: "none" (first found), "mindist", "maxforce",
            "netforce" (one synthetic net-wrench contact, in the world frame).

    Returns:
        The new sensor element.
    """
    side1 = _one_side(
        name,
        "1",
        geom1=(mujoco.mjtObj.mjOBJ_GEOM, geom1),
        body1=(mujoco.mjtObj.mjOBJ_BODY, body1),
        subtree1=(mujoco.mjtObj.mjOBJ_XBODY, subtree1),
        site=(mujoco.mjtObj.mjOBJ_SITE, site),
    )
    side2 = _one_side(
        name,
        "2",
        geom2=(mujoco.mjtObj.mjOBJ_GEOM, geom2),
        body2=(mujoco.mjtObj.mjOBJ_BODY, body2),
        subtree2=(mujoco.mjtObj.mjOBJ_XBODY, subtree2),
    )
    fields = tuple(data)
    unknown = [f for f in fields if f not in CONTACT_FIELDS]
    if unknown or not fields:
        raise ValueError(
            f"contact sensor {name!r}: data must be a non-empty subset of {list(CONTACT_FIELDS)}"
        )
    if reduce not in CONTACT_REDUCE:
        raise ValueError(
            f"contact sensor {name!r}: reduce must be one of {list(CONTACT_REDUCE)}, got {reduce!r}"
        )
    if num < 1:
        raise ValueError(f"contact sensor {name!r}: num must be >= 1, got {num}")
    bits = 0
    for field in fields:
        bits |= 1 << CONTACT_FIELDS[field][0]
    return spec.add_sensor(
        name=name,
        type=mujoco.mjtSensor.mjSENS_CONTACT,
        objtype=side1[0],
        objname=side1[1],
        reftype=side2[0],
        refname=side2[1],
        intprm=[bits, CONTACT_REDUCE[reduce], num],
    )


def add_distance_sensor(
    spec: mujoco.MjSpec, name: str, *, body1: str, body2: str, cutoff: float
) -> mujoco.MjsSensor:
    """Add a distance sensor (`mjSENS_GEOMDIST`, `<sensor><distance body1 body2 cutoff/>`) to `spec`.

    It reads the smallest signed distance in m between any geom of `body1` and any of `body2`
    (negative: penetration), clamped to `cutoff` (pairs farther apart than it are not computed).
    Like every sensor it only measures: the dynamics are the same with or without it.
    """
    if not cutoff > 0:
        raise ValueError(f"distance sensor {name!r}: cutoff must be > 0 m, got {cutoff}")
    return spec.add_sensor(
        name=name,
        type=mujoco.mjtSensor.mjSENS_GEOMDIST,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        objname=body1,
        reftype=mujoco.mjtObj.mjOBJ_BODY,
        refname=body2,
        cutoff=cutoff,
    )


def _one_side(
    sensor: str, side: str, **criteria: tuple[mujoco.mjtObj, str | None]
) -> tuple[mujoco.mjtObj, str]:
    given = {key: value for key, value in criteria.items() if value[1] is not None}
    if len(given) > 1:
        raise ValueError(f"contact sensor {sensor!r}: at most one of {list(criteria)} on side {side}")
    if not given:
        return mujoco.mjtObj.mjOBJ_UNKNOWN, ""
    return next(iter(given.values()))  # type: ignore[return-value]


@dataclass(frozen=True)
class ContactSensorLayout:
    """Where a compiled contact sensor's fields lie in `sensordata`.

    `adr` is the sensor's first index in sensordata; slot k occupies
    `[adr + k * slot_size, adr + (k + 1) * slot_size)`, and field f within a slot starts at
    `offsets[f]` and has `sizes[f]` scalars.
    """

    name: str
    adr: int
    num: int
    slot_size: int
    offsets: dict[str, int]
    sizes: dict[str, int]

    def field_index(self, field: str) -> np.ndarray:
        """Sensordata indices of `field` in every slot. Shape: (num, size)."""
        if field not in self.offsets:
            raise KeyError(
                f"contact sensor {self.name!r} does not report {field!r}; it reports {list(self.offsets)}"
            )
        start = self.adr + self.offsets[field]
        slots = start + self.slot_size * np.arange(self.num)
        return slots[:, None] + np.arange(self.sizes[field])[None, :]


def contact_sensor_layout(model: mujoco.MjModel, name: str) -> ContactSensorLayout:
    """Decode the sensordata layout of the contact sensor `name` in a compiled model."""
    sensor = model.sensor(name)
    if int(sensor.type[0]) != int(mujoco.mjtSensor.mjSENS_CONTACT):
        raise ValueError(f"sensor {name!r} is not a contact sensor")
    bits = int(model.sensor_intprm[sensor.id, 0])
    offsets: dict[str, int] = {}
    sizes: dict[str, int] = {}
    offset = 0
    # MuJoCo lays the fields out in mjtConDataField order, whatever order the XML listed them in
    for field, (bit, size) in sorted(CONTACT_FIELDS.items(), key=lambda item: item[1][0]):
        if bits & (1 << bit):
            offsets[field] = offset
            sizes[field] = size
            offset += size
    dim = int(sensor.dim[0])
    # the slot count follows from the compiled size, so the layout cannot disagree with sensordata
    nslot = dim // offset if offset else 0
    return ContactSensorLayout(
        name=name, adr=int(sensor.adr[0]), num=nslot, slot_size=offset, offsets=offsets, sizes=sizes
    )


class Contact(NamedTuple):
    """One entry of a contact list (debugging view).

    `dist` is the signed distance in m (negative: penetration); `force` the contact force in N in
    the contact frame (normal, tangent 1, tangent 2), the normal pointing from geom1 to geom2.
    """

    geom1: str
    geom2: str
    dist: float
    force: np.ndarray


def contact_list(model: mujoco.MjModel, data: mujoco.MjData) -> list[Contact]:
    """The contacts of one MjData on which mj_forward has run, with geom names and forces."""
    force = np.zeros(6)
    out = []
    for i in range(data.ncon):
        con = data.contact[i]
        mujoco.mj_contactForce(model, data, i, force)
        out.append(
            Contact(
                _geom_name(model, con.geom1), _geom_name(model, con.geom2), float(con.dist), force[:3].copy()
            )
        )
    return out


def _geom_name(model: mujoco.MjModel, geom: int) -> str:
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom) or f"geom{geom}"


class ContactReadout:
    """Batched reads of contact sensors, for a batch of simulations with `model`, a (num_envs,
    nsensordata) `sensordata` and a `_contact_layouts` cache (`BatchedSim`)."""

    model: mujoco.MjModel
    sensordata: np.ndarray
    _contact_layouts: dict[str, ContactSensorLayout]

    def contact_layout(self, name: str) -> ContactSensorLayout:
        """The sensordata layout of contact sensor `name` (cached)."""
        layout = self._contact_layouts.get(name)
        if layout is None:
            layout = contact_sensor_layout(self.model, name)
            self._contact_layouts[name] = layout
        return layout

    def contact_data(self, name: str, field: str) -> np.ndarray:
        """Field `field` of contact sensor `name` in every slot. Shape: (num_envs, num, size). A copy."""
        return self.sensordata[:, self.contact_layout(name).field_index(field)]

    def contact_count(self, name: str) -> np.ndarray:
        """Number of contacts matching sensor `name` (0 if none). Shape: (num_envs,), int."""
        return self.contact_data(name, "found")[:, 0, 0].astype(np.int64)

    def contact_found(self, name: str) -> np.ndarray:
        """Whether any contact matches sensor `name`. Shape: (num_envs,), bool.

        A sensor reporting only position-stage data (found, dist, pos, normal, tangent) describes the
        current state; one that also reports force, torque or velocities is evaluated with the other
        acceleration-stage outputs, on the last substep's contacts. With `current_derived=False`,
        every sensor describes the state before the last substep.
        """
        return self.contact_data(name, "found")[:, 0, 0] > 0

    def contact_force(self, name: str) -> np.ndarray:
        """Contact force in N, contact frame (normal from side 1 to 2, tangents). Shape: (num_envs, num, 3).

        Slots without a contact are zero; with reduce="netforce" the single slot is in the world frame.
        """
        return self.contact_data(name, "force")
