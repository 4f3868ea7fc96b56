"""Typed settings built from ROS 2 parameter YAML, validated on load.

A settings class is a frozen dataclass whose fields are declared with `param()`: unit, source
and allowed range live beside the field, as do-mpc's settings classes keep theirs. Values are
never defaulted in code; they come from config/ (and scenario or command-line overrides).
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from collections.abc import Callable, Mapping
from typing import Any

from ..errors import InputError


class SettingsError(InputError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""

    def __init__(self, key: str, problem: str, origin: str = ""):
        self.key, self.problem, self.origin = key, problem, origin
        where = f" (from {origin})" if origin else ""
        super().__init__(f"parameter '{_clip(key)}'{where}: {problem}")


def _clip(text: str, limit: int = 100) -> str:
    """At most about `limit` characters of an offending key or value (a message stays a line)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _show(raw: Any) -> str:
    return _clip(repr(raw))


def param(
    doc: str,
    *,
    unit: str = "pu",
    source: str = "proposed",
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: tuple[str, ...] | None = None,
    default: Any = dataclasses.MISSING,
) -> Any:
    """Declare a settings field: `doc` says what it is, `unit` and `source` where it comes from;
    `lo`/`hi` bound it (inclusive, or exclusive below with `lo_open`). `default` only for the
    settings of a program rather than of the plant (the rclpy adapter's runtime.*, which ROS 2
    declares with a default); plant and node parameters always come from config/."""
    meta = dict(doc=doc, unit=unit, source=source, lo=lo, hi=hi, lo_open=lo_open, choices=choices)
    return dataclasses.field(metadata=meta, default=default)


@dataclasses.dataclass(frozen=True)
class NodeSettings:
    """What every node's own section declares: its period and when an input counts as stale
    (each node's class says what it then does). The plant's period is the base tick T_b, of
    which every other period is a whole multiple (config.Config checks it)."""

    period_s: float = param("node period: a whole number of base ticks (the plant's period_s is the base tick "
                            "T_b)", unit="s", source="docs/architecture.md §3; bounds: at most 10 s (a slower loop "
                            "cannot follow the grid's seconds-long dynamics)", lo=0, lo_open=True, hi=10)
    stale_after_periods: int = param("periods without a newer input before it counts as stale and the node takes "
                                     "its safe behaviour", unit="periods", source="docs/architecture.md §4", lo=1)


Origin = Callable[[str], str]


def _check_range(key: str, value: float, meta: Mapping[str, Any], origin: Origin) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    unit = meta.get("unit", "")
    if lo is not None and (value <= lo if meta.get("lo_open") else value < lo):
        rel = ">" if meta.get("lo_open") else ">="
        raise SettingsError(key, f"{value} is out of range: must be {rel} {lo} {unit}", origin(key))
    if hi is not None and value > hi:
        raise SettingsError(key, f"{value} is out of range: must be <= {hi} {unit}", origin(key))


def _convert(key: str, typ: Any, raw: Any, meta: Mapping[str, Any], origin: Origin) -> Any:
    where = origin(key)
    if dataclasses.is_dataclass(typ):
        if not isinstance(raw, Mapping):
            raise SettingsError(key, f"expected a group of parameters, got {_show(raw)}", where)
        return build(typ, raw, key, origin)
    org = typing.get_origin(typ)
    if org is dict:
        _, item = typing.get_args(typ)
        if not isinstance(raw, Mapping):
            raise SettingsError(key, "expected a group of named entries", where)
        return {str(k): _convert(f"{key}.{k}", item, v, meta, origin) for k, v in raw.items()}
    if org in (list, tuple):
        (item, *_) = typing.get_args(typ)
        if not isinstance(raw, list | tuple):
            raise SettingsError(key, f"expected a list, got {_show(raw)}", where)
        values = [_convert(f"{key}[{i}]", item, v, meta, origin) for i, v in enumerate(raw)]
        return tuple(values)
    if typ is object:
        return raw
    if typ is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise SettingsError(key, f"expected a number, got {_show(raw)}", where)
        value = float(raw)
        if value != value or value in (float("inf"), float("-inf")):
            raise SettingsError(key, f"expected a finite number, got {_show(raw)}", where)
        _check_range(key, value, meta, origin)
        return value
    if typ is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise SettingsError(key, f"expected an integer, got {_show(raw)}", where)
        _check_range(key, raw, meta, origin)
        return raw
    if typ is bool:
        if not isinstance(raw, bool):
            raise SettingsError(key, f"expected true or false, got {_show(raw)}", where)
        return raw
    if typ is str:
        if not isinstance(raw, str):
            raise SettingsError(key, f"expected a string, got {_show(raw)}", where)
        choices = meta.get("choices")
        if choices and raw not in choices:
            raise SettingsError(key, f"{_show(raw)} is not one of {', '.join(choices)}", where)
        return raw
    raise TypeError(f"unsupported settings type {typ!r} for {key}")


def build(cls: type, data: Mapping[str, Any], prefix: str = "", origin: Origin = lambda _: "") -> Any:
    """Instantiate settings class `cls` from a parameter mapping, checking every key."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    join = (lambda n: f"{prefix}.{n}") if prefix else (lambda n: n)
    unknown = [k for k in data if k not in names]
    if unknown:
        key = join(str(unknown[0]))
        close = difflib.get_close_matches(str(unknown[0]), names, n=1)
        hint = f"; did you mean '{join(close[0])}'?" if close else f"; known: {', '.join(names)}"
        raise SettingsError(key, "unknown parameter" + hint, origin(key))
    values = {}
    for f in dataclasses.fields(cls):
        key = join(f.name)
        if f.name not in data:
            raise SettingsError(key, "missing (every parameter must be set in config/)", origin(prefix))
        values[f.name] = _convert(key, hints[f.name], data[f.name], f.metadata, origin)
    try:
        return cls(**values)
    except SettingsError as err:  # cross-field checks in __post_init__ name a relative key
        full = join(err.key)
        raise SettingsError(full, err.problem, origin(full)) from None


def build_field(cls: type, name: str, data: Mapping[str, Any], prefix: str = "",
                origin: Origin = lambda _: "") -> Any:
    """One field `name` of settings class `cls` from a parameter mapping, checked as build checks it."""
    key = f"{prefix}.{name}" if prefix else name
    (f,) = [f for f in dataclasses.fields(cls) if f.name == name]
    if name not in data:
        raise SettingsError(key, "missing (every parameter must be set in config/)", origin(prefix))
    return _convert(key, typing.get_type_hints(cls)[name], data[name], f.metadata, origin)


def walk(cls: type, prefix: str = "") -> list[tuple[str, Any, Mapping[str, Any]]]:
    """(dotted key, type, param() metadata) of every parameter of `cls`, nested groups
    flattened (entries of dict-typed fields have no metadata of their own)."""
    rows: list[tuple[str, Any, Mapping[str, Any]]] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            rows += walk(typ, key)
        else:
            rows.append((key, typ, f.metadata))
    return rows


def field_meta(cls: type, prefix: str = "") -> dict[str, Mapping[str, Any]]:
    """dotted parameter name -> the param() metadata of its settings field."""
    return {key: meta for key, _typ, meta in walk(cls, prefix)}


def describe(cls: type, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key, unit, source, doc) of every parameter of `cls`, for docs and `vshp params`."""
    return [(key, "-" if typ in (bool, str) else m.get("unit", ""), m.get("source", ""), m.get("doc", ""))
            for key, typ, m in walk(cls, prefix)]
