"""The scalar fields of a message as a dict (what results.py records of each message).

`scalars_plain` walks the message's attributes; `scalars` gives the same dict from a function
generated once per message class: one dict display of the class's scalar fields (its base
type fields and the type name), then one check that the message holds exactly those fields,
each of a plain scalar type, and nothing scalar elsewhere. Anything else (an extra attribute,
a numpy scalar, a subclass) takes the walk. test/test_msg_scalars.py checks the two agree.
"""

from __future__ import annotations

import dataclasses
import keyword
from collections.abc import Callable
from typing import Any

from . import messages as m

_SCALAR = int | float | str | bool
_PLAIN_TYPES = frozenset((int, float, str, bool))


def scalars_plain(msg: Any) -> dict[str, Any]:
    """{name: value} of every attribute of `msg` that is an int, float, str or bool."""
    return {k: v for k, v in vars(msg).items() if isinstance(v, _SCALAR)}


_EXTRACTORS: dict[type, Callable[[Any], dict[str, Any]]] = {}


def scalars(msg: Any) -> dict[str, Any]:
    """scalars_plain(msg), from the generated extractor of its class."""
    fn = _EXTRACTORS.get(type(msg))
    if fn is None:
        fn = _EXTRACTORS[type(msg)] = _extractor(type(msg))
    return fn(msg)


def _extractor(cls: type) -> Callable[[Any], dict[str, Any]]:
    typename = getattr(cls, "__msgtype__", None)
    if not dataclasses.is_dataclass(cls) or typename not in m.typestore().fielddefs:
        return scalars_plain
    try:
        base = {name for name, _, size in m._field_specs(typename) if size is None}
    except TypeError:  # a nested field type
        return scalars_plain
    names = [f.name for f in dataclasses.fields(cls)]
    if any(not n.isidentifier() or keyword.iskeyword(n) for n in names):
        return scalars_plain
    taken = [n for n in names if n in base or n == "__msgtype__"]
    others = [n for n in names if n not in taken]
    display = ", ".join(f"{n!r}: d[{n!r}]" for n in taken)
    rest = "".join(f" and not isinstance(d[{n!r}], _S)" for n in others)  # a scalar elsewhere: the walk
    src = ("def extract(msg):\n"
           "    d = msg.__dict__\n"
           "    try:\n"
           f"        out = {{{display}}}\n"
           f"        fits = len(d) == _n and _plain_types.issuperset(map(type, out.values())){rest}\n"
           "    except KeyError:\n"
           "        return _plain(msg)\n"
           "    return out if fits else _plain(msg)\n")
    env: dict[str, Any] = {"_plain": scalars_plain, "_plain_types": _PLAIN_TYPES, "_S": _SCALAR, "_n": len(names)}
    exec(compile(src, f"<scalars {typename}>", "exec"), env)  # the source holds only field names
    return env["extract"]
