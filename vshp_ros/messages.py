"""Message classes built from msg_defs/msg/*.msg, the single source of every message type.

The classes are rosbags dataclasses registered in a ROS 2 Jazzy typestore, so the same
definition serves the in-process runtime, the DDS transport (CDR on the wire) and the bag
writer. Nodes create messages with `make()` and read fields as attributes.
"""

from __future__ import annotations

import keyword
from collections.abc import Callable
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


@cache
def _stamp_classes() -> tuple[type, type]:
    return msg_class("builtin_interfaces/msg/Time"), msg_class("std_msgs/msg/Header")


def stamp(t: float) -> Any:
    """builtin_interfaces/Time for a simulation time in seconds (rounded to the nanosecond)."""
    ns = round(t * 1e9)
    return _stamp_classes()[0](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(t: float, frame_id: str = "") -> Any:
    time_cls, header_cls = _stamp_classes()
    ns = round(t * 1e9)
    return header_cls(stamp=time_cls(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)


#: make()'s newest header, (t, header), replaced whole (so a thread never sees half of it): the
#: messages made at one time share one header object (nothing changes a header after make())
_newest_header: list[tuple[float, Any]] = [(float("nan"), None)]


def _header_at(t: float) -> Any:
    """header(t), the same object as the previous call's when t is the same."""
    newest_t, hdr = _newest_header[0]
    if newest_t != t:
        hdr = header(t)
        _newest_header[0] = (t, hdr)
    return hdr


def stamp_ns(msg: Any) -> int:
    """Nanoseconds of a message's header stamp (or of a Clock message's clock)."""
    try:
        t = msg.header.stamp
    except AttributeError:
        t = msg.clock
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
        elif kind.name in ("ARRAY", "SEQUENCE") and spec[0][0].name == "BASE":
            (_, (base, _)), size = spec
            specs.append((name, base, size if kind.name == "ARRAY" else 0))
        else:  # a nested message, or an array of them (diagnostic_msgs/DiagnosticArray.status)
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


def _array_field(size: int) -> Callable[[Any], np.ndarray]:
    def convert(value: Any) -> np.ndarray:
        return np.zeros(size, dtype=np.float64) if value is None else np.asarray(value, dtype=np.float64)

    return convert


# make()'s rule per ROS base type, as an expression of the given value `v` (None when not
# given): coerce_scalar(base, value or 0), a string field not given is the empty string.
_SCALAR_RULES = {"float": "float({v}) if {v} else 0.0", "int": "int({v}) if {v} else 0",
                 "bool": "bool({v}) if {v} else False", "string": '"" if {v} is None else str({v} or 0)'}


def _scalar_rule(base: str) -> str:
    if base in ("string", "wstring"):
        return _SCALAR_RULES["string"]
    if base == "bool":
        return _SCALAR_RULES["bool"]
    return _SCALAR_RULES["float" if base.startswith("float") else "int"]


@cache
def _maker(typename: str) -> Callable[..., Any]:
    """make() for one type, generated once: a function whose keyword parameters are the type's
    fields (default None), each converted by make()'s rule, so a message costs one call (the
    lockstep runtime builds some 700 a simulated second)."""
    specs = _field_specs(typename)
    names = [name for name, _, _ in specs]
    env: dict[str, Any] = {"_cls": msg_class(typename), "_header": _header_at}
    args, lines = [], []
    for name, base, size in specs:
        if size is None:
            lines.append(f"{name}=" + _scalar_rule(base).format(v=name))
        else:
            env[f"_conv_{name}"] = _array_field(size)
            lines.append(f"{name}=_conv_{name}({name})")
        args.append(f"{name}=None")
    params = ", ".join(["_t", "*", *args]) if args else "_t"
    body = ", ".join(["header=_header(_t)", *lines])
    fn = "make_" + typename.rsplit("/", 1)[-1]  # named for the type in a TypeError (an unknown field)
    src = f"def {fn}({params}):\n    return _cls({body})\n"
    if len(set(names)) != len(names) or any(keyword.iskeyword(n) or not n.isidentifier() or n.startswith("_")
                                            for n in names):
        raise TypeError(f"{typename}: field names make() cannot take as keywords: {names}")
    exec(compile(src, f"<make {typename}>", "exec"), env)  # the source holds only the type's own field names
    return env[fn]


def maker(typename: str) -> Callable[..., Any]:
    """make() for one type: `maker(typename)(t, **fields)` is `make(typename, t, **fields)`,
    without make()'s second pass over the keyword arguments, which costs as much as building the
    message (the nodes' every-tick messages are made this way)."""
    return _maker(typename)


def make(typename: str, t: float, **fields: Any) -> Any:
    """A message of `typename` stamped at sim time `t`; fields not given are zero."""
    try:
        return _maker(typename)(t, **fields)
    except TypeError:
        unknown = set(fields) - {name for name, _, _ in _field_specs(typename)}
        if unknown:
            raise TypeError(f"{typename} has no field(s) {sorted(unknown)}") from None
        raise


@cache
def _clock_class() -> type:
    return msg_class(CLOCK)


def clock(t: float) -> Any:
    return _clock_class()(clock=stamp(t))


def serialize(msg: Any) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes, typename: str) -> Any:
    return typestore().deserialize_cdr(data, typename)
