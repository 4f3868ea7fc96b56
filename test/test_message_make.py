"""messages.make() builds every message type exactly as its field rules say (the generated
per-type constructor against the rules written out field by field)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vshp_ros import messages as m


def reference_make(typename, t, **fields):
    """make() as written before its generated constructors: field by field."""
    values = {}
    for name, base, size in m._field_specs(typename):
        given = fields.pop(name, None)
        if size is None:
            values[name] = m.coerce_scalar(base, "" if given is None and base in ("string", "wstring") else given or 0)
        elif given is None:
            values[name] = np.zeros(size, dtype=np.float64)
        else:
            values[name] = np.asarray(given, dtype=np.float64)
    if fields:
        raise TypeError(f"{typename} has no field(s) {sorted(fields)}")
    return m.msg_class(typename)(header=m.header(t), **values)


def same(a, b) -> bool:
    va, vb = vars(a), vars(b)
    if list(va) != list(vb):
        return False
    for k in va:
        x, y = va[k], vb[k]
        if k == "header":
            if (x.stamp.sec, x.stamp.nanosec, x.frame_id) != (y.stamp.sec, y.stamp.nanosec, y.frame_id):
                return False
        elif isinstance(x, np.ndarray):
            if not (isinstance(y, np.ndarray) and x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)):
                return False
        elif type(x) is not type(y) or not (x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))):
            return False
        if isinstance(x, float) and math.copysign(1.0, x) != math.copysign(1.0, y):
            return False
    return True


def sample_values(base, size, i):
    if size is not None:
        return [None, [0.5] * (size or 3), np.arange(size or 2, dtype=float)][i % 3]
    if base in ("string", "wstring"):
        return [None, "", "mpc", 0][i % 4]
    if base == "bool":
        return [None, True, False, 1][i % 4]
    if base.startswith("float"):
        return [None, 0.25, -0.0, float("nan"), float("inf"), 3, np.float64(1.5)][i % 7]
    return [None, 7, 0, 2.0][i % 4]


@pytest.mark.parametrize("typename", sorted(m.msg_definitions()))
def test_make_equals_the_field_rules_for_every_type(typename):
    specs = m._field_specs(typename)
    for i in range(8):
        fields = {name: sample_values(base, size, i + j) for j, (name, base, size) in enumerate(specs)}
        fields = {k: v for k, v in fields.items() if v is not None or i % 2}  # given as None, or left out
        t = 12.345678901 + i
        assert same(m.make(typename, t, **fields), reference_make(typename, t, **fields)), fields
        assert same(m.maker(typename)(t, **fields), reference_make(typename, t, **fields)), fields


def test_make_names_an_unknown_field():
    with pytest.raises(TypeError, match=r"has no field\(s\) \['nope'\]"):
        m.make(m.PLANT_MEASUREMENT, 0.0, g=1.0, nope=2.0)


def test_a_maker_names_its_type_and_the_unknown_field():
    with pytest.raises(TypeError, match=r"make_PlantMeasurement\(\) got an unexpected keyword argument 'nope'"):
        m.maker(m.PLANT_MEASUREMENT)(0.0, g=1.0, nope=2.0)
