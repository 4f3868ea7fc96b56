"""Defense in depth (issue 14), node level: inputs held one by one, the fallback governor and
its bumpless transfers, and the unit's protection."""

from __future__ import annotations

import math

import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.nodes import plant_simulator, pll_estimator
from vshp_ros.nodes.base import FREQUENCY, MEASUREMENT, SETPOINTS, STATE, VOLTAGE, VSG_COMMAND


def _plant(overrides=None, scenario="steady"):
    sc, cfg = resolve(scenario, overrides)
    return plant_simulator.create(cfg, sc), cfg


# -- item 1: every node holds only its stale inputs ------------------------------------------
def test_the_plant_applies_a_fresh_vsg_command_while_the_setpoints_are_stale():
    plant, _ = _plant()
    plant.receive(SETPOINTS, m.make(m.SETPOINTS, 0.0, p_g_ref=0.8, g_ref=0.7, source="mpc"))
    plant.receive(VSG_COMMAND, m.make(m.CONVERTER_COMMAND, 0.0, p_g_cmd=0.8))
    plant.tick(0.0)
    t = plant.stale_after_s + 0.05  # the setpoint is now stale, the command below is fresh
    plant.receive(VSG_COMMAND, m.make(m.CONVERTER_COMMAND, t, p_g_cmd=0.6))
    state = plant.tick(t)[STATE]
    assert SETPOINTS in plant.stale and VSG_COMMAND not in plant.stale
    assert state.p_g_cmd == pytest.approx(0.6)
    assert plant.g_ref_wanted == pytest.approx(0.7)  # the stale setpoint's g* is held


def test_the_plant_holds_a_stale_vsg_command_but_applies_fresh_setpoints():
    plant, _ = _plant()
    plant.receive(VSG_COMMAND, m.make(m.CONVERTER_COMMAND, 0.0, p_g_cmd=0.8))
    plant.tick(0.0)
    t = plant.stale_after_s + 0.05
    plant.receive(SETPOINTS, m.make(m.SETPOINTS, t, p_g_ref=0.7, g_ref=0.75, source="mpc"))
    state = plant.tick(t)[STATE]
    assert VSG_COMMAND in plant.stale and SETPOINTS not in plant.stale
    assert plant.g_ref_wanted == pytest.approx(0.75) and state.p_g_ref == pytest.approx(0.7)
    assert state.p_g_cmd == pytest.approx(0.8)


def test_the_pll_keeps_estimating_frequency_from_a_fresh_angle_while_the_measurement_is_stale():
    sc, cfg = resolve("steady")
    pll = pll_estimator.create(cfg, sc)
    dt = pll.period_s
    pll.receive(MEASUREMENT, m.make(m.PLANT_MEASUREMENT, 0.0, p_g=0.8, omega=1.0))
    w = 2 * math.pi * 50.0 * 0.01  # a 1 % frequency rise: the angle advances 0.01 * 2 pi f per s
    t, out = 0.0, {}
    n = int(round(2.0 / dt))
    for k in range(n):
        t = k * dt
        pll.receive(VOLTAGE, m.make(m.VOLTAGE_PHASOR, t, magnitude=1.0, angle=math.remainder(w * t, 2 * math.pi)))
        out = pll.tick(t)
    assert MEASUREMENT in pll.stale and VOLTAGE not in pll.stale

    assert out[FREQUENCY].delta_f == pytest.approx(0.01, rel=0.05)  # the angle was used
    assert pll.diagnostics()["held_p_g_steps"] > 0
