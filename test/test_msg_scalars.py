"""The generated scalar-field extractor (msg_scalars.scalars) gives what the attribute walk
gives, for every message type and odd field values; the CSV's in-line cell formatting gives
what _fmt_cell gives."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from msg_samples import sample

from vshp_ros import messages as m
from vshp_ros.msg_scalars import scalars, scalars_plain
from vshp_ros.results import _cells, _fmt_cell

TYPES = sorted(m.msg_definitions())
ODD = [math.nan, -0.0, 7, True, "x", np.float64(1.5), np.int64(3), np.zeros(2), None, [1.0]]


def variants(msg):
    yield msg
    for name in vars(msg):
        for v in ODD:
            other = copy.copy(msg)
            setattr(other, name, v)
            yield other
    extra = copy.copy(msg)
    extra.extra = 1.0
    yield extra


def same(a, b) -> bool:
    pairs = zip(a.values(), b.values(), strict=True)
    return list(a) == list(b) and all(x is y or x == y or (x != x and y != y) for x, y in pairs)


@pytest.mark.parametrize("typename", [*TYPES, m.CLOCK])
def test_the_extractor_agrees_with_the_walk(typename):
    n = 0
    for msg in variants(sample(typename)):
        assert same(scalars(msg), scalars_plain(msg)), vars(msg)
        n += 1
    assert n > len(ODD)


def test_a_plant_state_gives_every_field_and_the_type_name():
    msg = sample(m.PLANT_STATE)
    got = scalars(msg)
    assert list(got)[-1] == "__msgtype__" and "header" not in got
    assert got["g"] == msg.g and len(got) == len(vars(msg)) - 1


def test_cells_format_as_fmt_cell():
    row = [0.1, -0.0, math.nan, math.inf, -math.inf, 1e-300, 5e-324, 1 / 3, np.float64(0.2), np.float64(math.nan),
           True, False, 3, None, "mpc", "", "a,b"]
    assert _cells(row) == [_fmt_cell(v) for v in row]


@pytest.mark.parametrize("typename", ["diagnostic_msgs/msg/DiagnosticArray", "rcl_interfaces/msg/ParameterEvent"])
def test_a_message_holding_a_sequence_of_messages_takes_the_walk(typename):
    # What an rclpy run's bag holds besides the vshp topics (/diagnostics, /parameter_events):
    # a sequence of nested messages is no scalar field, and no reason to fail (CI of 75e012b).
    store = m.typestore()
    cls = store.types[typename]
    stamp = store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2)
    if typename.startswith("diagnostic"):
        msg = cls(header=store.types["std_msgs/msg/Header"](stamp=stamp, frame_id="f"), status=[])
    else:
        msg = cls(stamp=stamp, node="/vshp/mpc", new_parameters=[], changed_parameters=[], deleted_parameters=[])
    assert scalars(msg) == scalars_plain(msg)
    assert scalars(msg)["__msgtype__"] == typename
