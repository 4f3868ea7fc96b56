"""Physics checks that would catch a wrong plant or grid model (issue 2, item 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vshp_ros.models.plant import DELTA_F, H_ST, N_PLANT, OMEGA, Q_HR, G, PlantModel, Q
from vshp_ros.models.turbine import mechanical_power

TICK = 0.01


def simulate(model: PlantModel, x, p_g, g_ref, p_g_cmd, seconds, dt=TICK, substeps=2, record=False):
    rows = []
    for _ in range(int(round(seconds / dt))):
        x, p_g = model.advance(x, p_g, g_ref, p_g_cmd, dt, substeps)
        if record:
            rows.append(list(x) + [p_g])
    return (x, p_g, np.array(rows)) if record else (x, p_g)


def test_stationary_point_matches_reference(shared):
    x, p_g = PlantModel(shared).stationary_state()
    assert p_g == pytest.approx(0.8)
    assert x[OMEGA] == pytest.approx(0.985, abs=1e-12)  # eq. (8) at P_g = 0.8
    assert x[G] == pytest.approx(0.7597, abs=1e-3)
    assert x[Q] == pytest.approx(0.7767, abs=1e-3)
    assert x[H_ST] == pytest.approx(0.9578, abs=1e-3)
    assert x[Q_HR] == pytest.approx(x[Q], abs=1e-12)
    assert mechanical_power(x[Q], x[G], x[OMEGA], shared.plant) == pytest.approx(0.8, abs=1e-10)


def test_stationary_point_does_not_drift(shared):
    model = PlantModel(shared)
    x0, p_g0 = model.stationary_state()
    x, p_g = simulate(model, list(x0), p_g0, x0[G], p_g0, 60.0)
    assert max(abs(a - b) for a, b in zip(x, x0, strict=True)) < 1e-6
    assert abs(p_g - p_g0) < 1e-6


def test_closing_the_guide_vane_raises_surge_tank_head_first(shared):
    model = PlantModel(shared)
    x0, p_g0 = model.stationary_state()
    _, _, rows = simulate(model, list(x0), p_g0, x0[G] - 0.1, p_g0, 5.0, record=True)
    h_st = rows[:, H_ST]
    assert h_st[100] > x0[H_ST] + 1e-3  # after 1 s
    assert np.all(np.diff(h_st[:200]) >= -1e-12)  # rising over the first 2 s
    assert rows[-1, Q] < x0[Q]  # and the turbine flow falls


def test_more_load_lowers_the_frequency(shared):
    model = PlantModel(shared)
    x0, p_g0 = model.stationary_state()
    model.network.add_load(100.0)
    x, _ = simulate(model, list(x0), p_g0, x0[G], p_g0, 1.0)
    assert x[DELTA_F] < -1e-4
    rates, _ = model.rates(x0, p_g0, x0[G])
    h_sys = sum(u.h_s * u.s_mva for u in shared.grid.units.values()) / shared.grid.s_sys_mva
    assert rates[DELTA_F] == pytest.approx(-(100.0 / shared.grid.s_sys_mva) / (2 * h_sys), rel=1e-12)


def test_surge_tank_level_is_the_integral_of_the_net_inflow(shared):
    model = PlantModel(shared)
    x0, p_g0 = model.stationary_state()
    dt = 0.001
    _, _, rows = simulate(model, list(x0), p_g0, x0[G] - 0.2, p_g0, 20.0, dt=dt, substeps=1, record=True)
    inflow = np.concatenate(([0.0], rows[:, Q_HR] - rows[:, Q]))  # q_hr = q at the start
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (inflow[1:] + inflow[:-1]) * dt)))
    change = rows[:, H_ST] - x0[H_ST]
    assert np.max(np.abs(change)) > 0.05  # the test has something to measure
    np.testing.assert_allclose(change, integral[1:] / shared.plant.waterway.c_s_s, atol=1e-7)


def test_grid_settles_at_the_droop_frequency(shared):
    """With the VSHP output fixed, only the governors' permanent droop holds the frequency:
    delta_f = -dP_load / (1/R_p + D_l) on the grid base."""
    model = PlantModel(shared)
    x0, p_g0 = model.stationary_state()
    load_mw = -160.0
    model.network.add_load(load_mw)
    x, _ = simulate(model, list(x0), p_g0, x0[G], p_g0, 1500.0, dt=0.1, substeps=2)
    gov = shared.grid.governor
    expected = -(load_mw / shared.grid.s_sys_mva) / (1 / gov.r_p + shared.grid.d_l)
    assert x[DELTA_F] == pytest.approx(expected, rel=1e-3)
    assert expected > 0  # shedding load raises the frequency


def test_unit_trip_removes_power_and_inertia(shared):
    model = PlantModel(shared)
    h_before = model.network.h_sys()
    model.network.trip("G2", 350.0, 0.5)
    g2 = shared.grid.units["G2"]
    assert model.network.h_sys() == pytest.approx(h_before - 0.5 * g2.h_s * g2.s_mva / shared.grid.s_sys_mva)
    assert model.network.dp_load == pytest.approx(350.0 / shared.grid.s_sys_mva)
    assert model.network.weights()[1] == pytest.approx(0.5 * g2.s_mva / shared.grid.s_sys_mva)
    with pytest.raises(KeyError, match="G9"):
        model.network.trip("G9", 1.0, 0.5)


def test_state_vector_layout(shared):
    model = PlantModel(shared)
    x, _ = model.stationary_state()
    assert len(x) == N_PLANT + 3 * len(shared.grid.units)
    assert all(math.isfinite(v) for v in x)
