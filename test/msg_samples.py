"""Sample messages for the tests: every field of a type set to a distinct value, from the
field definitions of the typestore (no per-type table)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vshp_ros import messages as m

TICK_S = 0.01  # the base tick (docs/architecture.md §4)


def sample(typename: str, k: int = 1, t: float | None = None) -> Any:
    """A message of `typename` (or a rosgraph_msgs Clock) stamped at `t` (default: tick k, k * 10 ms)
    with every field set from k and its position i in the definition (the header is field 0):
    strings "<name>-<k>", bools k odd, integers k + i, floats k + i + 0.125; the j-th array field
    k + j, k + j + 0.5, ... with its fixed size, or 3 + k elements for a sequence."""
    t = k * TICK_S if t is None else t
    if typename == m.CLOCK:
        return m.clock(t)
    _, fields = m.typestore().fielddefs[typename]
    values: dict[str, Any] = {}
    arrays = 0
    for i, (name, (kind, spec)) in enumerate(fields):
        if name == "header":
            continue
        if kind.name == "BASE":
            base = spec[0]
            values[name] = (f"{name}-{k}" if base == "string" else bool(k % 2) if base == "bool"
                            else k + i if base.startswith(("int", "uint")) else k + i + 0.125)
        else:
            size = spec[1] if kind.name == "ARRAY" else 3 + k
            values[name] = np.arange(size, dtype=np.float64) * 0.5 + k + arrays
            arrays += 1
    return m.make(typename, t, **values)
