"""The input check of nodes/base.py (`check_message`): why a message is unusable (a NaN or
Inf field, or one outside a port's limits), or None.

`check_message` walks the message's fields; `message_check(cls, limits)` is the same check
generated once per message class and port (the fields and limits known in advance), so that a
message costs one call without a loop or a dict lookup per field (the lockstep runtime checks
some 1 200 messages a simulated second). test/test_input_checks.py checks the two agree.
"""

from __future__ import annotations

import dataclasses
import keyword
import math
from collections.abc import Callable, Mapping
from functools import lru_cache
from typing import Any

import numpy as np

from .. import messages as m

Limits = Mapping[str, tuple[float, float]]


def check_field(name: str, value: Any, limits: Limits) -> str | None:
    """The problem with one field (NaN/Inf, or outside its limits), or None; the header and
    text fields have none."""
    if type(value) is float:  # the common case, without the general path's lists
        if not math.isfinite(value):
            return f"{name} = {value}"
    elif name == "header" or isinstance(value, str | bool):
        return None
    else:
        problem = _non_finite(name, value)
        if problem is not None:
            return problem
    if name in limits:
        lo, hi = limits[name]
        if not lo <= value <= hi:
            return f"{name} = {value} outside [{lo}, {hi}]"
    return None


def check_message(msg: Any, limits: Limits) -> str | None:
    """Why `msg` is unusable (a NaN or Inf field, or one outside `limits`), or None: the
    first field, in definition order, with a problem."""
    for name, value in vars(msg).items():
        problem = check_field(name, value, limits)
        if problem is not None:
            return problem
    return None


def _non_finite(name: str, value: Any) -> str | None:
    """check_field's NaN/Inf test of a field that is not a plain float (arrays, ints)."""
    values = value.tolist() if hasattr(value, "tolist") else [value]
    values = values if isinstance(values, list) else [values]
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            return f"{name} = {v}"
    return None


def message_check(cls: type, limits: Limits) -> Callable[[Any], str | None]:
    """check_message(msg, limits) for messages of the dataclass `cls`, generated once."""
    return _generated(cls, tuple(sorted(limits.items())))


@lru_cache(maxsize=256)
def _generated(cls: type, limits: tuple[tuple[str, tuple[float, float]], ...]) -> Callable[[Any], str | None]:
    bounds = dict(limits)
    names = [f.name for f in dataclasses.fields(cls)] if dataclasses.is_dataclass(cls) else []
    if not names or any(not n.isidentifier() or keyword.iskeyword(n) for n in names):
        return lambda msg: check_message(msg, bounds)
    env: dict[str, Any] = {"_isfinite": math.isfinite, "_field": check_field, "_limits": bounds,
                           "_plain": check_message, "_n": len(names), "_ndarray": np.ndarray, "_f64": np.float64,
                           "_sum": sum}
    lines = ["def check(msg):",
             "    if len(msg.__dict__) != _n:",  # not the class's own fields: the general walk
             "        return _plain(msg, _limits)"]
    fast = _all_good(cls, names, bounds, env)
    if fast:  # every field as its type declares and within bounds: no problem, without the walk below
        lines += [f"    {', '.join(f'v{i}' for i in range(len(names)))}, = {', '.join(f'msg.{n}' for n in names)},",
                  f"    if {fast}:",
                  "        return None"]
    for i, name in enumerate(names):
        lines += [f"    v = msg.{name}",
                  "    if type(v) is float:",
                  "        if not _isfinite(v):",
                  f"            return f'{name} = {{v}}'"]
        if name in bounds:
            env[f"_lo{i}"], env[f"_hi{i}"] = bounds[name]
            lines += [f"        if not _lo{i} <= v <= _hi{i}:",
                      f"            return f'{name} = {{v}} outside [{{_lo{i}}}, {{_hi{i}}}]'"]
        if name == "header":  # check_field: a header that is not a float has no problem
            continue
        # check_field: a str or a bool has no problem (others, subclasses too, go through it)
        lines += ["    elif type(v) is not str and type(v) is not bool:",
                  f"        p = _field({name!r}, v, _limits)",
                  "        if p is not None:",
                  "            return p"]
    lines.append("    return None")
    exec(compile("\n".join(lines) + "\n", f"<check {cls.__name__}>", "exec"), env)  # field names only
    return env["check"]


def _all_good(cls: type, names: list[str], bounds: Mapping[str, tuple[float, float]], env: dict[str, Any]) -> str:
    """The generated check's first test, as the source of one expression over v0, v1, ... (the
    fields in order): true only when the field walk would find no problem, so that a good
    message, nearly every one, costs a type test per field, one comparison per bounded field
    and one isfinite of a sum; the walk then runs only for a message with a problem, to name
    its first one. Every field must have the type its .msg declares: a float (within finite
    bounds, which proves it finite, or else part of the sum: a finite sum has no NaN or Inf
    term), an int within its bounds, a str, a bool, a float array without bounds (its sum in the
    sum), the header anything but a float, a field the .msg does not declare a str. "" (no
    fast test) for any other field or class."""
    try:
        specs = {name: (base, size) for name, base, size in m._field_specs(cls.__msgtype__)}
    except (AttributeError, KeyError, TypeError):
        return ""
    terms, summed = [], []
    for i, name in enumerate(names):
        v, bound = f"v{i}", bounds.get(name)
        if name == "header":
            terms.append(f"type({v}) is not float")
            continue
        if name not in specs:  # rosbags' own __msgtype__ (a str: no problem either way)
            terms.append(f"type({v}) is str")
            continue
        base, size = specs[name]
        if bound is not None:
            env[f"_lo{i}"], env[f"_hi{i}"] = bound
        if size is None and base.startswith("float"):
            terms.append(f"type({v}) is float")
            if bound is not None:
                terms.append(f"_lo{i} <= {v} <= _hi{i}")
            if bound is None or not (math.isfinite(bound[0]) and math.isfinite(bound[1])):
                summed.append(v)
        elif size is None and base in ("string", "wstring", "bool"):
            terms.append(f"type({v}) is {'bool' if base == 'bool' else 'str'}")
        elif size is None and base.startswith(("int", "uint", "byte", "char", "octet")):
            terms.append(f"type({v}) is int")
            if bound is not None:
                terms.append(f"_lo{i} <= {v} <= _hi{i}")
        elif size is not None and base.startswith("float") and bound is None:
            terms.append(f"type({v}) is _ndarray and {v}.dtype == _f64 and {v}.ndim == 1")
            summed.append(f"_sum({v}.tolist())")
        else:
            return ""
    if summed:
        terms.append(f"_isfinite({' + '.join(summed)})")
    return " and ".join(terms)
