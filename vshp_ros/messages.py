"""Message classes built from msg_defs/msg/*.msg, the single source of every message type.

The classes are rosbags dataclasses registered in a ROS 2 Jazzy typestore, so the same
definition serves the in-process runtime, the DDS transport (CDR on the wire) and the bag
writer. Nodes create messages with `make()` and read fields as attributes.
"""

from __future__ import annotations

from functools import cache, lru_cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from .paths import msg_dir

PACKAGE = "vshp_msgs"

# Type names used across the project.
PLANT_MEASUREMENT = "vshp_msgs/msg/PlantMeasurement"
VOLTAGE_PHASOR = "vshp_msgs/msg/VoltagePhasor"
PLANT_STATE = "vshp_msgs/msg/PlantState"
GRID_EVENT = "vshp_msgs/msg/GridEvent"
FREQUENCY_ESTIMATE = "vshp_msgs/msg/FrequencyEstimate"
POWER_BALANCE = "vshp_msgs/msg/PowerBalance"
HYDRAULIC_ESTIMATE = "vshp_msgs/msg/HydraulicEstimate"
SETPOINTS = "vshp_msgs/msg/Setpoints"
MPC_DIAGNOSTICS = "vshp_msgs/msg/MpcDiagnostics"
CONVERTER_COMMAND = "vshp_msgs/msg/ConverterCommand"
CONTROL_EVENT = "vshp_msgs/msg/ControlEvent"
CLOCK = "rosgraph_msgs/msg/Clock"


def msg_definitions() -> dict[str, str]:
    """Full type name -> .msg text, for every file in msg_defs/msg."""
    return {
        f"{PACKAGE}/msg/{path.stem}": path.read_text()
        for path in sorted(msg_dir().glob("*.msg"))
    }


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """ROS 2 Jazzy typestore with the vshp_msgs types registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in msg_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def msg_class(typename: str) -> type:
    return typestore().types[typename]


def stamp(t: float) -> Any:
    """builtin_interfaces/Time for a simulation time in seconds (rounded to the nanosecond)."""
    ns = round(t * 1e9)
    return msg_class("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(t: float, frame_id: str = "") -> Any:
    return msg_class("std_msgs/msg/Header")(stamp=stamp(t), frame_id=frame_id)


def stamp_ns(msg: Any) -> int:
    """Nanoseconds of a message's header stamp (or of a Clock message's clock)."""
    t = msg.header.stamp if hasattr(msg, "header") else msg.clock
    return t.sec * 1_000_000_000 + t.nanosec


@cache
def _field_specs(typename: str) -> tuple[tuple[str, str, int | None], ...]:
    """(name, base type, array size or None) of every field but the header."""
    _, fields = typestore().fielddefs[typename]
    specs = []
    for name, (kind, spec) in fields:
        if name == "header":
            continue
        if kind.name == "BASE":
            specs.append((name, spec[0], None))
        elif kind.name in ("ARRAY", "SEQUENCE"):
            (_, (base, _)), size = spec
            specs.append((name, base, size if kind.name == "ARRAY" else 0))
        else:
            raise TypeError(f"{typename}.{name}: nested field types are not supported by make()")
    return tuple(specs)


def coerce_scalar(base: str, value: Any) -> Any:
    """`value` as the Python type of the ROS base type `base` (string, bool, float*, integers)."""
    if base in ("string", "wstring"):
        return str(value)
    if base == "bool":
        return bool(value)
    if base.startswith("float"):
        return float(value)
    return int(value)


def make(typename: str, t: float, **fields: Any) -> Any:
    """A message of `typename` stamped at sim time `t`; fields not given are zero."""
    values: dict[str, Any] = {}
    for name, base, size in _field_specs(typename):
        given = fields.pop(name, None)
        if size is None:
            values[name] = coerce_scalar(base, "" if given is None and base in ("string", "wstring") else given or 0)
        elif given is None:
            values[name] = np.zeros(size, dtype=np.float64)
        else:
            values[name] = np.asarray(given, dtype=np.float64)
    if fields:
        raise TypeError(f"{typename} has no field(s) {sorted(fields)}")
    return msg_class(typename)(header=header(t), **values)


def clock(t: float) -> Any:
    return msg_class(CLOCK)(clock=stamp(t))


def serialize(msg: Any) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes, typename: str) -> Any:
    return typestore().deserialize_cdr(data, typename)
