"""The fast paths of the models compute what the component functions compute, bit for bit.

The plant's right-hand side (models.plant.PlantModel._make_rhs, with the unit governors of
models.grid.governor_block) and its RK4 arithmetic, the hydraulic block's RK4 prediction, Jacobians
and measured outputs (models.hydraulics) are written out with their constants hoisted, for
speed; the matrix exponential of the discretisation calls scipy's kernels directly. Here they
are checked against the readable composition of the component functions of models.servo,
models.waterway, models.turbine, models.generator, models.grid and models.optimal_speed (and
against scipy.linalg.expm), at random states away from the stationary point, with a tripped unit
and a load change: equal to the last bit, so studies and runs give unchanged results.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from vshp_ros.control import kalman_model as km
from vshp_ros.control.discretise import expm_dense, zoh
from vshp_ros.models import hydraulics as hyd
from vshp_ros.models.converter import clip_command, converter_power
from vshp_ros.models.generator import speed_rate
from vshp_ros.models.grid import GOVERNOR_STATES, frequency_rate, governor_rates
from vshp_ros.models.optimal_speed import optimal_speed
from vshp_ros.models.plant import DELTA_F, H_ST, N_PLANT, OMEGA, Q_HR, G, PlantModel, Q
from vshp_ros.models.servo import guide_vane_rate
from vshp_ros.models.turbine import flow_rate, mechanical_power
from vshp_ros.models.waterway import headrace_flow_rate, surge_tank_rate, turbine_head


def composed_rates(model: PlantModel, x, p_g, g_ref):
    """dx/dt of eqs. (1)-(4), (6), (8) composed from the component functions (the plant model
    as it was written before its fast path)."""
    s = model.s.plant
    g, q, q_hr, h_st, omega, delta_f = x[G], x[Q], x[Q_HR], x[H_ST], x[OMEGA], x[DELTA_F]
    h = turbine_head(h_st, q, q_hr, s.waterway)
    p_m = mechanical_power(q, g, omega, s)
    omega_ref = optimal_speed(p_g, s.optimal_speed)
    dx = [guide_vane_rate(g, g_ref, s.servo.t_g_s), flow_rate(q, g, h, omega, s),
          headrace_flow_rate(h_st, q, q_hr, s.waterway), surge_tank_rate(q, q_hr, s.waterway.c_s_s),
          speed_rate(omega, p_m, p_g, omega_ref, s.generator.h_s, s.generator.d), 0.0,
          model.two_pi_f0 * delta_f]
    dp_units = 0.0
    for i, weight in enumerate(model.network.weights()):
        k = N_PLANT + GOVERNOR_STATES * i
        dz, dgate, dw, dp_m = governor_rates(x[k], x[k + 1], x[k + 2], delta_f, model.s.grid.governor)
        dx += [dz, dgate, dw]
        dp_units += weight * dp_m
    rocof = frequency_rate(model.network.h_sys(), dp_units, model.vshp_scale * (p_g - model.p_g0),
                           model.network.dp_load, delta_f, model.s.grid.d_l)
    dx[DELTA_F] = rocof
    return dx, (h, p_m, rocof, omega_ref, dp_units)


def composed_advance(model: PlantModel, x, p_g, g_ref, p_g_cmd, dt, substeps):
    """RK4 through models.hydraulics.rk4_step with the exact converter lag at each stage."""
    c = model.s.plant.converter
    cmd = clip_command(p_g_cmd, c.p_min, c.p_max)
    h = dt / substeps
    pg = p_g
    for _ in range(substeps):
        stage = {0.0: pg, 0.5: converter_power(pg, cmd, 0.5 * h, c.t_c_s), 1.0: converter_power(pg, cmd, h, c.t_c_s)}
        x = hyd.rk4_step(lambda z, frac, stage=stage: composed_rates(model, z, stage[frac], g_ref)[0], x, h)
        pg = stage[1.0]
    return x, pg


def random_states(model: PlantModel, n: int, seed: int = 7):
    rng = np.random.default_rng(seed)
    x0, p_g0 = model.stationary_state()
    for _ in range(n):
        x = [v + float(d) for v, d in zip(x0, rng.normal(0.0, 0.05, len(x0)), strict=True)]
        yield x, p_g0 + float(rng.normal(0.0, 0.15)), x0[G] + float(rng.normal(0.0, 0.1))


@pytest.mark.parametrize("grid_event", ["none", "load", "trip"])
def test_plant_rates_equal_the_composed_equations_bit_for_bit(shared, grid_event):
    model = PlantModel(shared)
    if grid_event == "load":
        model.network.add_load(-160.0)
    elif grid_event == "trip":
        unit = model.network.units[1]
        model.network.trip(unit.name, 350.0, 0.5)
    checked = 0
    for x, p_g, g_ref in random_states(model, 200):
        dx, out = model.rates(x, p_g, g_ref)
        ref, (h, p_m, rocof, omega_ref, dp_units) = composed_rates(model, x, p_g, g_ref)
        assert dx == ref
        assert (out.h, out.p_m, out.rocof, out.omega_ref, out.dp_units) == (h, p_m, rocof, omega_ref, dp_units)
        checked += 1
    assert checked == 200


def test_plant_rates_cover_every_piece_of_the_optimal_speed_curve(shared):
    """Eq. (8) is piecewise: below the first knot, between knots and above the last."""
    model = PlantModel(shared)
    x, _ = model.stationary_state()
    knots = shared.plant.optimal_speed.knots_p_g
    for p_g in (knots[0] - 0.2, knots[0], 0.5 * (knots[0] + knots[-1]), knots[-1], knots[-1] + 0.1):
        assert model.rates(x, p_g, x[G])[1].omega_ref == optimal_speed(p_g, shared.plant.optimal_speed)


def test_plant_advance_equals_rk4_over_the_composed_equations_bit_for_bit(shared):
    model = PlantModel(shared)
    model.network.add_load(-160.0)
    x, p_g = model.stationary_state()
    x_ref, p_g_ref = list(x), p_g
    g0 = x[G]
    for k in range(300):
        g_ref, cmd = g0 - 0.02 * math.sin(0.05 * k), 0.8 - 0.2 * math.sin(0.03 * k)
        x, p_g = model.advance(x, p_g, g_ref, cmd, 0.01, 2)
        x_ref, p_g_ref = composed_advance(model, x_ref, p_g_ref, g_ref, cmd, 0.01, 2)
        assert x == x_ref and p_g == p_g_ref
    assert abs(x[H_ST] - model.stationary_state()[0][H_ST]) > 1e-4  # the state moved


def composed_jacobians(x, u, p):
    """models.hydraulics.jacobians as written before its fast path: element by element."""
    g, q, q_hr = float(x[hyd.G]), float(x[hyd.Q]), float(x[hyd.Q_HR])
    omega = float(u[hyd.OMEGA])
    ww, tb = p.waterway, p.turbine
    throttle = 2.0 * ww.f_0 * abs(q_hr - q)
    dh = np.zeros(4)
    dh[hyd.Q], dh[hyd.Q_HR], dh[hyd.H_ST] = -throttle - 2.0 * ww.f_p1 * abs(q), throttle, 1.0
    kq = 1.0 / (tb.t_w1_s * tb.q_r_over_q_rt)
    a = np.zeros((4, 4))
    a[hyd.G, hyd.G] = -1.0 / p.servo.t_g_s
    a[hyd.Q] = kq * p.h_r_over_h_rt * dh
    a[hyd.Q, hyd.G] += kq * 2.0 * q * q / g**3
    a[hyd.Q, hyd.Q] -= kq * 2.0 * q / g**2
    a[hyd.Q_HR, hyd.Q] = throttle / ww.t_w2_s
    a[hyd.Q_HR, hyd.Q_HR] = (-throttle - 2.0 * ww.f_p2 * abs(q_hr)) / ww.t_w2_s
    a[hyd.Q_HR, hyd.H_ST] = -1.0 / ww.t_w2_s
    a[hyd.H_ST, hyd.Q] = -1.0 / ww.c_s_s
    a[hyd.H_ST, hyd.Q_HR] = 1.0 / ww.c_s_s
    b = np.zeros((4, 2))
    b[hyd.G, hyd.G_REF] = 1.0 / p.servo.t_g_s
    b[hyd.Q, hyd.OMEGA] = -kq * 2.0 * tb.sigma * omega
    dpm_dq, dpm_dg, dpm_domega = hyd.power_slopes(q, g, omega, p)
    dpm = np.zeros(4)
    dpm[hyd.G], dpm[hyd.Q] = dpm_dg, dpm_dq
    return a, b, dh, dpm, dpm_domega


def hydraulic_points(shared, n=200, seed=3):
    rng = np.random.default_rng(seed)
    model = PlantModel(shared)
    x0, _ = model.stationary_state()
    for _ in range(n):
        x = np.array(x0[:4]) + rng.normal(0.0, 0.05, 4)
        yield x, np.array([x0[G] + rng.normal(0.0, 0.1), x0[OMEGA] + rng.normal(0.0, 0.05)])


def test_hydraulic_jacobians_equal_the_element_by_element_construction(shared):
    p = shared.plant
    for x, u in hydraulic_points(shared):
        jac = hyd.jacobians(x, u, p)
        a, b, dh, dpm, dpm_domega = composed_jacobians(x, u, p)
        for got, want in ((jac.a, a), (jac.b, b), (jac.dh_dx, dh), (jac.dpm_dx, dpm)):
            assert got.shape == want.shape and got.dtype == want.dtype
            assert np.array_equal(got, want)
        assert jac.dpm_domega == dpm_domega


def test_hydraulic_integrate_equals_rk4_over_derivatives(shared):
    p = shared.plant
    for x, u in hydraulic_points(shared, 50):
        def f(z, _c, u=u):
            return hyd.derivatives(z[0], z[1], z[2], z[3], float(u[0]), float(u[1]), p)

        z = [float(v) for v in x]
        for _ in range(3):
            z = hyd.rk4_step(f, z, 0.02 / 3)
        got = hyd.integrate(x, u, 0.02, 3, p)
        assert got.tolist() == z


def test_advance_from_a_given_first_slope_equals_advance_computing_it(shared):
    """The plant simulator hands `advance` the slope its publish computed at the same point."""
    model = PlantModel(shared)
    for x, p_g, g_ref in random_states(model, 50):
        k1 = model.rates(x, p_g, g_ref)[0]
        assert model.advance(x, p_g, g_ref, 0.7, 0.01, 2, k1) == model.advance(x, p_g, g_ref, 0.7, 0.01, 2)


def test_measured_outputs_and_slopes_equal_head_power_and_their_jacobians_bit_for_bit(shared):
    p = shared.plant
    checked = 0
    for x, u in hydraulic_points(shared):
        h, p_m, dh, dpm, dpm_domega = hyd.outputs_and_slopes(x, u[hyd.OMEGA], p)
        jac = hyd.jacobians(x, u, p)
        assert (h, p_m) == (hyd.head(x, p), hyd.power(x, u[hyd.OMEGA], p))
        assert np.array_equal(dh, jac.dh_dx) and np.array_equal(dpm, jac.dpm_dx) and dpm_domega == jac.dpm_domega
        y, c = km.measurement(x, u, p)
        assert np.array_equal(y, km.outputs(x, u, p)) and np.array_equal(c, km.jacobians(x, u, p).c)
        checked += 1
    assert checked == 200


def test_state_and_output_jacobians_are_the_two_halves_of_jacobians(shared):
    p = shared.plant
    for x, u in hydraulic_points(shared, 20):
        jac = hyd.jacobians(x, u, p)
        a, b = hyd.state_jacobians(x, u, p)
        dh, dpm, dpm_domega = hyd.output_jacobians(x, u, p)
        assert np.array_equal(a, jac.a) and np.array_equal(b, jac.b)
        assert np.array_equal(dh, jac.dh_dx) and np.array_equal(dpm, jac.dpm_dx) and dpm_domega == jac.dpm_domega


def exponent_cases():
    rng = np.random.default_rng(11)
    for scale in (1e-3, 0.02, 0.2, 1.0, 5.0, 60.0):  # no squaring up to many squarings
        for n in (2, 6, 9):
            yield rng.normal(0.0, scale, (n, n))
    dense = rng.normal(0.0, 1.0, (6, 6))
    yield np.triu(dense)  # scipy's triangular path: expm_dense hands these to scipy
    yield np.tril(dense)
    yield np.diag(np.diag(dense))
    yield np.zeros((4, 4))


def test_expm_dense_equals_scipy_expm_bit_for_bit():
    n_cases = 0
    for a in exponent_cases():
        assert np.array_equal(expm_dense(a), expm(a)), a
        n_cases += 1
    assert n_cases == 22
    assert expm_dense(np.eye(3, dtype=np.float32)).dtype == expm(np.eye(3, dtype=np.float32)).dtype


def test_expm_dense_runs_scipys_kernels_on_the_filters_and_the_mpcs_matrices(shared, monkeypatch):
    """Not the fallback: the augmented matrices of the zero-order hold are neither triangular nor
    diagonal, so the kernels run (and give scipy's result, above)."""
    from vshp_ros.control import discretise

    def no_fallback(a):
        raise AssertionError("fell back to scipy.linalg.expm")

    monkeypatch.setattr(discretise, "expm", no_fallback)
    for x, u in hydraulic_points(shared, 10):
        a, b = hyd.state_jacobians(x, u, shared.plant)
        f, g, _ = zoh(a, b, None, 0.02)
        block = np.zeros((6, 6))
        block[:4, :4], block[:4, 4:] = a, b
        assert np.array_equal(f, expm(block * 0.02)[:4, :4]) and np.array_equal(g, expm(block * 0.02)[:4, 4:])


class _ScanGuard:
    """models.servo.ServoReferenceGuard.apply as written before WindowExtremes: a scan of the
    window's values every call."""

    def __init__(self, g_min, g_max, rate, window_s, g_0):
        self.g_min, self.g_max, self.dg_max, self.window_s = g_min, g_max, rate * window_s, window_s
        self.history, self.g_ref = [], min(g_max, max(g_min, g_0))

    def apply(self, t, g_wanted):
        from vshp_ros.models.timebase import TIME_TOL_S

        g = min(self.g_max, max(self.g_min, g_wanted))
        hist = self.history
        if not hist:
            hist.append((t, self.g_ref))
        while hist and t - hist[0][0] >= self.window_s - TIME_TOL_S:
            hist.pop(0)
        if hist:
            values = [v for _, v in hist]
            g = min(min(values) + self.dg_max, max(max(values) - self.dg_max, g))
        hist.append((t, g))
        self.g_ref = g
        return g


def test_the_servo_guard_with_window_extremes_equals_the_scan_of_its_window():
    from vshp_ros.models.servo import ServoReferenceGuard

    rng = np.random.default_rng(2)
    fast, scan = ServoReferenceGuard(0.1, 1.3, 0.2, 0.2, 0.7), _ScanGuard(0.1, 1.3, 0.2, 0.2, 0.7)
    t, limited = 0.0, 0
    for _ in range(5000):
        t += float(rng.choice([0.01, 0.01, 0.02, 0.005, 0.3]))  # ticks, late ticks, a gap beyond the window
        wanted = float(rng.choice([scan.g_ref + rng.normal(0.0, 0.01), rng.uniform(-0.5, 2.0)]))
        got, want = fast.apply(t, wanted), scan.apply(t, wanted)
        assert got == want
        limited += got != min(1.3, max(0.1, wanted))
    assert fast.rate_limited == limited > 100  # the rate limit acted, often


def test_the_applied_rate_guard_with_window_extremes_equals_the_scan_of_its_window():
    from vshp_ros.control.fallback import AppliedRateGuard
    from vshp_ros.models.timebase import REL_TOL, TIME_TOL_S

    class ScanGuard(AppliedRateGuard):  # apply() as written before WindowExtremes
        def apply(self, t, g_wanted):
            t = round(t * 1e9) * 1e-9
            g = g_wanted
            if self.set_at is not None:
                t_set, g_set = self.set_at
                step = self.rate * max(t - t_set, 0.0)
                if abs(g - g_set) > step * (1 + REL_TOL):
                    g = g_set + math.copysign(step * (1 - REL_TOL), g - g_set)
            hist = self.scanned = getattr(self, "scanned", [])
            while hist and t - hist[0][0] >= self.window_s - TIME_TOL_S:
                hist.pop(0)
            if hist:
                lo_v, hi_v = min(v for _, v in hist), max(v for _, v in hist)
                dg = self.rate * self.window_s
                if max(hi_v, g) - min(lo_v, g) > dg * (1 + REL_TOL):
                    g = min(lo_v + dg * (1 - REL_TOL), max(hi_v - dg * (1 - REL_TOL), g))
            hist.append((t, g))
            if self.set_at is None or g != self.set_at[1]:
                self.set_at = (t, g)
            return g

    rng = np.random.default_rng(4)
    fast, scan = AppliedRateGuard(0.2, 0.2), ScanGuard(0.2, 0.2)
    t, changed = 0.0, 0
    for _ in range(5000):
        t += float(rng.choice([0.02, 0.02, 0.2, 0.01, 0.5]))
        wanted = 0.7 + float(rng.normal(0.0, 0.05))
        got = fast.apply(t, wanted)
        assert got == scan.apply(t, wanted)
        changed += got != wanted
    assert changed > 100
