"""Every .msg of msg_defs parses and round-trips through CDR unchanged (issue 2, item 2)."""

from __future__ import annotations

import numpy as np
import pytest
from msg_samples import sample

from vshp_ros import messages as m

NAMES = sorted(m.msg_definitions())


def test_every_design_message_exists():
    expected = {"PlantMeasurement", "VoltagePhasor", "PlantState", "GridEvent", "FrequencyEstimate",
                "PowerBalance", "HydraulicEstimate", "Setpoints", "MpcDiagnostics", "ConverterCommand", "ControlEvent"}
    assert {n.rsplit("/", 1)[1] for n in NAMES} == expected


@pytest.mark.parametrize("typename", NAMES)
def test_cdr_round_trip(typename):
    msg = sample(typename, t=12.345678901)
    data = m.serialize(msg)
    assert data[:4] == b"\x00\x01\x00\x00"  # little-endian plain CDR (XCDR1) header
    back = m.deserialize(data, typename)
    assert m.stamp_ns(back) == 12_345_678_901
    for name, _, size in m._field_specs(typename):
        if size is None:
            assert getattr(back, name) == getattr(msg, name)
        else:
            np.testing.assert_array_equal(getattr(back, name), getattr(msg, name))
    assert m.serialize(back) == data


def test_every_message_starts_with_a_header():
    for name, text in m.msg_definitions().items():
        first = next(line for line in text.splitlines() if line.strip() and not line.startswith("#"))
        assert first.split()[:2] == ["std_msgs/Header", "header"], name


def test_make_rejects_unknown_fields():
    with pytest.raises(TypeError, match="no field"):
        m.make(m.SETPOINTS, 0.0, p_g_reference=0.8)


def test_fixed_size_covariance():
    from vshp_ros.models.layout import N_HYDRAULIC

    msg = m.make(m.HYDRAULIC_ESTIMATE, 0.0)
    assert msg.covariance.shape == (N_HYDRAULIC**2,)
