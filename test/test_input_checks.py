"""The generated per-class input check (nodes/input_checks.py `message_check`) gives what the
field walk `check_message` gives, for every message type, port limits and bad field."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from msg_samples import sample

from vshp_ros import messages as m
from vshp_ros.nodes.input_checks import check_message, message_check
from vshp_ros.nodes.plausibility import PLAUSIBLE
from vshp_ros.nodes.registry import ENTRIES

TYPES = sorted(m.msg_definitions())


def variants(msg):
    """`msg` as it is and with each field in turn set to every kind of bad or odd value."""
    yield msg
    for name, value in vars(msg).items():
        if name == "header":
            continue
        bad = ([np.array([1.0, math.nan]), np.array([math.inf, 0.0]), np.zeros(0), [0.5, math.nan],
                np.array([math.inf, -math.inf]), np.array([1e308, 1e308]),  # a NaN sum; a finite walk, an Inf sum
                np.array([[0.5, math.nan]]), np.array([1, 2])]
               if isinstance(value, np.ndarray) else
               [math.nan, math.inf, -math.inf, 1e9, -1e9, 0.0, -0.0, 3, True, "x", np.float64(math.nan), None])
        for v in bad:
            other = copy.copy(msg)
            setattr(other, name, v)
            yield other


def port_limits():
    limits = [{}, dict(PLAUSIBLE)]
    for entry in ENTRIES.values():
        limits += [dict(p.limits) for p in entry.node_class().inputs]
    return limits


@pytest.mark.parametrize("typename", TYPES)
def test_the_generated_check_agrees_with_the_field_walk(typename):
    msg = sample(typename)
    cls = type(msg)
    compared = 0
    for limits in port_limits():
        check = message_check(cls, limits)
        for variant in variants(msg):
            try:
                want = check_message(variant, limits)
            except TypeError:  # a comparison the field walk cannot make (None, a list): so must the check
                with pytest.raises(TypeError):
                    check(variant)
                continue
            assert check(variant) == want, (typename, limits, vars(variant))
            compared += 1
    assert compared > len(vars(msg))


def test_a_message_with_an_extra_attribute_takes_the_field_walk():
    msg = sample(m.PLANT_MEASUREMENT)
    msg.extra = math.nan
    assert check_message(msg, {}) == "extra = nan"
    assert message_check(type(msg), {})(msg) == "extra = nan"


def test_a_bad_field_is_named_and_the_limits_hold():
    msg = m.make(m.PLANT_MEASUREMENT, 1.0, g=0.5, omega=1.0)
    check = message_check(type(msg), {"omega": (0.5, 1.5), "g": (0.0, 1.0)})
    assert check(msg) is None
    msg.omega = 2.0
    assert check(msg) == "omega = 2.0 outside [0.5, 1.5]"
    msg.g = math.inf
    assert check(msg) == "g = inf"  # the first field in definition order


@pytest.mark.parametrize("typename", TYPES)
def test_every_type_has_the_fast_test_of_a_good_message(typename):
    """The generated check first tests the whole message in one expression (input_checks._all_good);
    without it every good message would take the field walk."""
    import dataclasses

    from vshp_ros.nodes.input_checks import _all_good

    cls = type(sample(typename))
    names = [f.name for f in dataclasses.fields(cls)]
    for limits in port_limits():
        assert _all_good(cls, names, limits, {}), (typename, limits)


def test_a_good_message_whose_float_sum_overflows_is_still_good():
    """The fast test sums the unbounded floats: a sum that overflows falls to the field walk."""
    msg = m.make(m.SETPOINTS, 1.0, p_g_ref=1e308, g_ref=1e308)
    check = message_check(type(msg), {})
    assert check(msg) is None and check_message(msg, {}) is None
    msg.g_ref = math.inf
    assert check(msg) == check_message(msg, {}) == "g_ref = inf"
