"""cyclonedds-python IdlStruct classes generated from the rosbags field definitions of every
message type (msg_defs/ and the ROS 2 Jazzy built-ins they use), the same way rosidl generates
the DDS IDL: module `pkg::msg::dds_`, struct `T_`, final (not @appendable), keyless, no
@optional members, so a writer sends XCDR1 (`00 01 00 00` header) and the bytes equal rosbags'
CDR (docs/architecture.md §5; test_dds_wire checks it).

The transport writes and reads raw CDR bytes (rosbags serializes and deserializes); the
classes define the DDS topic type: its name, its XTypes type information and its (empty) key.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from cyclonedds.idl import IdlStruct, make_idl_struct
from cyclonedds.idl import types as t

from ... import messages as m
from .names import dds_type

# ROS 2 base types -> IDL types (rosidl maps char and byte to 8-bit unsigned octets).
_BASE: dict[str, Any] = {
    "bool": bool, "byte": t.byte, "char": t.uint8, "int8": t.int8, "uint8": t.uint8,
    "int16": t.int16, "uint16": t.uint16, "int32": t.int32, "uint32": t.uint32,
    "int64": t.int64, "uint64": t.uint64, "float32": t.float32, "float64": t.float64,
}


def _field_type(kind: Any, spec: Any) -> Any:
    name = kind.name
    if name == "BASE":
        base, bound = spec
        if base == "string":
            return t.bounded_str[bound] if bound else str
        if base not in _BASE:
            raise TypeError(f"base type '{base}' is not supported")
        return _BASE[base]
    if name == "NAME":
        return idl_class(spec)
    if name == "ARRAY":
        (sub_kind, sub_spec), length = spec
        return t.array[_field_type(sub_kind, sub_spec), length]
    if name == "SEQUENCE":
        (sub_kind, sub_spec), bound = spec
        sub = _field_type(sub_kind, sub_spec)
        return t.sequence[sub, bound] if bound else t.sequence[sub]
    raise TypeError(f"field kind {name} is not supported")


@cache
def idl_class(ros_type: str) -> type[IdlStruct]:
    """The IdlStruct of ROS 2 type `pkg/msg/T`, named `pkg::msg::dds_::T_`, final, keyless."""
    _consts, fields = m.typestore().fielddefs[ros_type]
    annotations = {fname: _field_type(kind, spec) for fname, (kind, spec) in fields}
    if not annotations:  # an empty ROS message carries one uint8, as rosidl generates it
        annotations = {"structure_needs_at_least_one_member": t.uint8}
    cls = make_idl_struct(ros_type.split("/")[-1] + "_", dds_type(ros_type), annotations)
    cls.__idl_annotations__["extensibility"] = "final"
    return cls


def _to_idl_value(ftype: Any, value: Any) -> Any:
    if isinstance(ftype, type) and issubclass(ftype, IdlStruct):
        return to_idl(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_to_idl_value(None, v) if not hasattr(v, "__msgtype__") else to_idl(v) for v in value]
    return value


def to_idl(msg: Any) -> IdlStruct:
    """A rosbags message as an instance of its IdlStruct (for checks and tools; the transport
    itself sends rosbags' bytes)."""
    cls = idl_class(msg.__msgtype__)
    values = {}
    for fname, ftype in cls.__annotations__.items():
        values[fname] = _to_idl_value(ftype, getattr(msg, fname))
    return cls(**values)


def serialize_idl(msg: Any) -> bytes:
    """What a cyclonedds-python DataWriter sends for `msg`: the IdlStruct's XCDR1 bytes,
    padded to a multiple of 4 as DataWriter.write pads them."""
    data = to_idl(msg).serialize(use_version_2=False)
    return data.ljust((len(data) + 3) & ~3, b"\0")
