"""Generic field copy between the project's messages (rosbags dataclasses, messages.py) and
ROS 2 Python message classes (`vshp_msgs.msg.*`, `std_msgs.msg.Header`, ...), driven by the
field definitions of the rosbags typestore, so it needs neither rclpy nor a per-type table.

The adapter itself moves CDR bytes (rclpy's raw subscriptions and `publish(bytes)`), which is
exact and cheaper; these functions are for code that wants typed rclpy messages (tests, tools
publishing by hand, user code on a Jazzy machine).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from ... import messages as m

Resolver = Callable[[str], type]

_DTYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64,
}


def ros_class(typename: str) -> type:
    """The rosidl-generated Python class of `pkg/msg/Type` (needs the package built)."""
    pkg, kind, name = typename.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _fields(typename: str) -> list[tuple[str, Any, Any]]:
    _, fields = m.typestore().fielddefs[typename]
    return [(name, kind.name, spec) for name, (kind, spec) in fields]


def to_ros(msg: Any, resolve: Resolver = ros_class, typename: str | None = None) -> Any:
    """A ROS 2 Python message with the fields of `msg` (a messages.py message)."""
    typename = typename or msg.__msgtype__
    out = resolve(typename)()
    for name, kind, spec in _fields(typename):
        value = getattr(msg, name)
        if kind == "BASE":
            setattr(out, name, m.coerce_scalar(spec[0], value))
        elif kind == "NAME":
            setattr(out, name, to_ros(value, resolve, spec))
        else:  # ARRAY or SEQUENCE
            (ekind, espec), _ = spec
            if ekind.name == "NAME":
                setattr(out, name, [to_ros(v, resolve, espec) for v in value])
            else:
                items = value.tolist() if hasattr(value, "tolist") else value
                setattr(out, name, [m.coerce_scalar(espec[0], v) for v in items])
    return out


def from_ros(ros_msg: Any, typename: str) -> Any:
    """The messages.py message (rosbags dataclass) of type `typename` with the fields of a ROS 2
    Python message."""
    values = {}
    for name, kind, spec in _fields(typename):
        value = getattr(ros_msg, name)
        if kind == "BASE":
            values[name] = m.coerce_scalar(spec[0], value)
        elif kind == "NAME":
            values[name] = from_ros(value, spec)
        else:
            (ekind, espec), _ = spec
            if ekind.name == "NAME":
                values[name] = [from_ros(v, espec) for v in value]
            elif espec[0] in _DTYPES:
                values[name] = np.array(list(value), dtype=_DTYPES[espec[0]])
            else:
                values[name] = [m.coerce_scalar(espec[0], v) for v in value]
    return m.msg_class(typename)(**values)
