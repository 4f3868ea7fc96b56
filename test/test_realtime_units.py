"""Realtime rules in the estimators, controllers and the plant, node by node, in-process
(docs/architecture.md §4): steps over the elapsed time between the samples actually used, held
or missing samples hold the estimate and never make a derivative spike, the plant guards its
actuators and survives a stall."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.control.kalman import HydraulicKalmanFilter
from vshp_ros.control.pid_governor import PidGovernor
from vshp_ros.control.pll import TypeTwoPll, wrap_angle
from vshp_ros.control.power_balance import FirstOrderLowPass
from vshp_ros.models.plant import G
from vshp_ros.models.servo import ServoReferenceGuard
from vshp_ros.nodes import kalman_filter, plant_simulator, pll_estimator
from vshp_ros.nodes.base import FREQUENCY, MEASUREMENT, SETPOINTS, STATE, VOLTAGE, VSG_COMMAND

T = 0.01
W0 = 2 * math.pi * 50.0


def _pll_node():
    scenario, cfg = resolve("load-step-1pct")
    return pll_estimator.create(cfg, scenario)


def _feed_pll(node, k_samples, delta_f):
    """Voltage samples of a grid at constant delta_f, stamped k T for k in k_samples; the node
    steps every tick 0..max (a tick whose sample is missing finds the previous one)."""
    samples = {k: m.make(m.VOLTAGE_PHASOR, k * T, magnitude=1.0, angle=wrap_angle(W0 * delta_f * k * T))
               for k in k_samples}
    out = []
    for k in range(max(k_samples) + 1):
        if k in samples:
            node.receive(VOLTAGE, samples[k])
        node.receive(MEASUREMENT, m.make(m.PLANT_MEASUREMENT, k * T, g=0.76, h_st=0.96, h=0.95, p_m=0.8,
                                         omega=0.985, p_g=0.8))
        f = node.tick(k * T)[FREQUENCY]
        out.append((f.delta_f, f.rocof))
    return np.array(out)


def test_pll_node_holds_through_missing_samples_without_a_rocof_spike():
    """At delta_f = 0.4 % one missing sample used to double the next phase error: ROCOF
    0.0074 pu/s, through k_d = 10 s a 0.07 pu P_g step, and delta_f 0.1 % off (0.1 pu more
    through k_p = 100). The PLL locked on the grid now shows neither."""
    df = 0.004
    node = _pll_node()
    node.pll.reset(0.0, df)
    ks = [k for k in range(200) if k not in (120, 150, 151, 152, 170)]  # one, then three missing
    out = _feed_pll(node, ks, df)
    locked = out[100:]
    assert np.abs(locked[:, 1]).max() < 1e-6  # no ROCOF where there is none
    assert np.abs(locked[:, 0] - df).max() < 1e-7
    d = node.diagnostics()
    assert d["held_steps"] == 5 and d["skipped_samples"] == 5 and d["relocks"] == 0
    assert d["longest_gap_s"] == pytest.approx(0.04)


def test_pll_with_a_fixed_period_shows_the_spike_this_guards_against():
    """The fixed-period loop (the old behaviour, still what step() does without dt) is the
    reference: the same missing sample there gives a large ROCOF."""
    node = _pll_node()
    pll = TypeTwoPll(node.pll.gains, T, 50.0)
    pll.reset(0.0, 0.004)
    rocof = [pll.step(wrap_angle(W0 * 0.004 * k * T)).rocof for k in range(1, 200) if k != 120]
    assert max(abs(r) for r in rocof[100:]) > 5e-3


def test_pll_relocks_after_a_gap_longer_than_the_staleness_window():
    node = _pll_node()
    df = 0.004
    node.pll.reset(0.0, df)
    # 2 s without a sample: the angle turned by 2.5 rad, unusable as a phase error
    out = _feed_pll(node, list(range(100)) + list(range(300, 400)), df)
    assert node.diagnostics()["relocks"] == 1
    assert np.abs(out[300:, 1]).max() < 1e-6 and np.abs(out[300:, 0] - df).max() < 1e-7


def test_pll_with_elapsed_time_tracks_a_ramp_sampled_irregularly():
    node = _pll_node()
    pll = node.pll
    rate = -5e-3  # pu/s
    rng = np.random.default_rng(3)
    t, out = 0.0, []
    pll.step(0.0)
    for _ in range(600):
        dt = T * int(rng.choice([1, 1, 1, 2, 3]))
        t += dt
        o = pll.step(wrap_angle(W0 * rate * t * t / 2), dt)
        out.append((t, o.delta_f, o.rocof))
    out = np.array(out)
    late = out[out[:, 0] > 3.0]
    # a 0.25 Hz/s ramp, a quarter of the samples missing: the interpolated angle is off by the
    # ramp's curvature only (the fixed-period loop is off by 0.06 in delta_f, 0.3 pu/s in ROCOF)
    assert np.abs(late[:, 1] - rate * late[:, 0]).max() < 3e-5
    assert np.abs(late[:, 2] - rate).max() < 3e-4


def test_low_pass_over_the_elapsed_time_equals_the_same_time_in_periods():
    a, b = FirstOrderLowPass(0.25, T), FirstOrderLowPass(0.25, T)
    for _ in range(3):
        a.step(1.0)
    b.step(1.0, 3 * T)
    assert b.y == pytest.approx(a.y, rel=1e-12)


def test_kalman_prediction_over_a_gap_equals_the_prediction_in_periods(cfg):
    node = kalman_filter.create(*reversed(resolve("steady")))
    kf: HydraulicKalmanFilter = node.filter
    u = np.array([kf.x_0[0] - 0.05, 0.985])
    x, p = kf.predicted(u, 0.1)
    for _ in range(5):
        kf.predict(u)
    assert x == pytest.approx(kf.x, abs=1e-12)
    assert p == pytest.approx(kf.covariance, abs=1e-15)


def test_kalman_node_uses_measurement_stamps_not_its_own_ticks():
    scenario, cfg = resolve("steady")
    node = kalman_filter.create(cfg, scenario)
    x0 = node.filter.x.copy()

    def meas(t):
        return m.make(m.PLANT_MEASUREMENT, t, g=x0[0], h_st=x0[3], h=0.95, p_m=0.8, omega=0.985, p_g=0.8)

    node.receive(MEASUREMENT, meas(0.0))
    node.tick(0.0)
    node.tick(0.02)  # the measurement of 0.02 is late: nothing to update with
    node.receive(MEASUREMENT, meas(0.02))
    node.tick(0.04)  # now it is in, and the one of 0.04 is not yet
    d = node.diagnostics()
    assert d["updates"] == 2 and d["predict_only_steps"] == 1 and d["predicted_steps"] == 2
    assert node._t_prev == pytest.approx(0.02)  # the filter stands at the measurement's stamp


def test_pid_integrates_over_the_elapsed_time():
    a = PidGovernor(3.0, 0.6, 0.1, 1.3, 0.2, 0.02, 0.76)
    b = PidGovernor(3.0, 0.6, 0.1, 1.3, 0.2, 0.02, 0.76)
    a.step(0.9855, 0.985)
    a.step(0.9855, 0.985)
    b.step(0.9855, 0.985)
    b.step(0.9855, 0.985, 0.02)
    assert a.integral == pytest.approx(b.integral)
    b.step(0.9855, 0.985, 0.04)
    a.step(0.9855, 0.985)
    a.step(0.9855, 0.985)
    assert b.integral == pytest.approx(a.integral)


def test_servo_guard_rate_limits_and_clips_whatever_arrives():
    guard = ServoReferenceGuard(0.1, 1.3, 0.2, 0.2, 0.76)
    applied = [guard.apply(k * T, 2.9) for k in range(1, 400)]
    assert max(applied) == pytest.approx(1.3) and applied[-1] == pytest.approx(1.3)
    a = np.array([0.76] + applied)
    for lag in range(1, 20):  # any two values less than 0.2 s apart: at most 0.04 apart
        assert np.abs(a[lag:] - a[:-lag]).max() <= 0.04 + 1e-12
    # a step beyond the rate is delivered at the rate: 0.04 at once, 0.04 more every 0.2 s
    assert a[1] - a[0] == pytest.approx(0.04) and a[21] - a[1] == pytest.approx(0.04)
    assert guard.rate_limited > 0 and guard.range_limited == 399


def test_servo_guard_passes_the_mpc_steps_unchanged():
    guard = ServoReferenceGuard(0.1, 1.3, 0.2, 0.2, 0.76)
    g, out = 0.76, []
    for k in range(1, 200):
        if k % 20 == 1:
            g -= 0.04
        out.append(guard.apply(k * T, g) == g)
    assert all(out) and guard.rate_limited == 0


def _plant(scenario="load-step-1pct"):
    sc, cfg = resolve(scenario)
    return plant_simulator.create(cfg, sc)


def test_plant_applies_a_foreign_g_ref_within_its_end_stops_and_rate():
    plant = _plant()
    g0 = plant.x[G]
    sp = m.make(m.SETPOINTS, 0.0, p_g_ref=2.9, g_ref=2.9, source="mpc")
    plant.receive(SETPOINTS, sp)
    plant.receive(VSG_COMMAND, m.make(m.CONVERTER_COMMAND, 0.0, p_g_cmd=2.9, saturated=False))
    states = [plant.tick(k * T)[STATE] for k in range(300)]
    g_ref = np.array([s.g_ref for s in states])
    assert g_ref.max() <= 1.3 and g_ref[-1] == pytest.approx(1.3)
    assert g_ref[0] - g0 == pytest.approx(0.04) and g_ref[20] - g0 == pytest.approx(0.08)
    assert max(s.p_g_ref for s in states) == 1.0 and max(s.p_g_cmd for s in states) == 1.0
    assert max(s.p_g for s in states) <= 1.0


def test_plant_catches_up_a_stall_in_bounded_steps():
    """Two seconds without a step (the process stopped) used to be one RK4 step of 2 s:
    OverflowError in the turbine. Now the gap is integrated tick by tick, equal to stepping
    every tick with the same commands held."""
    a, b = _plant(), _plant()
    for plant in (a, b):
        plant.receive(SETPOINTS, m.make(m.SETPOINTS, 0.0, p_g_ref=0.8, g_ref=0.5, source="mpc"))
        plant.tick(0.0)
    for k in range(1, 201):
        a.tick(k * T)
    out = b.tick(200 * T)[STATE]
    assert all(math.isfinite(v) for v in b.x)
    assert out.omega == pytest.approx(a.x[4], abs=1e-12) and b.x == pytest.approx(a.x, abs=1e-12)
    d = b.diagnostics()
    assert d["catch_ups"] == 1 and d["caught_up_ticks"] == 199 and d["longest_catch_up_s"] == pytest.approx(2.0)
    assert a.diagnostics()["catch_ups"] == 0


def test_mpc_node_shifts_its_plan_by_the_steps_elapsed_while_stale():
    """Stale inputs 0.6 s after its last step (the node late or stalled): the plan it applies
    from is the one made then, advanced by the three MPC steps elapsed, not by one."""
    from vshp_ros.nodes import mpc_controller
    from vshp_ros.nodes.base import FREQUENCY, KALMAN, MPC_SETPOINTS, POWER_BALANCE

    scenario, cfg = resolve("load-step-1pct")
    node = mpc_controller.create(cfg, scenario)
    msgs = {
        KALMAN: m.make(m.HYDRAULIC_ESTIMATE, 0.0, g=0.76, q=0.78, q_hr=0.78, h_st=0.96, covariance=[0.0] * 16),
        FREQUENCY: m.make(m.FREQUENCY_ESTIMATE, 0.0, delta_f=0.004, rocof=0.002),
        POWER_BALANCE: m.make(m.POWER_BALANCE, 0.0, p_pb=-0.65, delta_f_filtered=0.0, rocof_filtered=0.0,
                              h_grid=65.19),
        MEASUREMENT: m.make(m.PLANT_MEASUREMENT, 0.0, g=0.76, h_st=0.96, h=0.95, p_m=0.8, omega=0.985, p_g=0.8),
    }
    for topic, msg in msgs.items():
        node.receive(topic, msg)
    node.tick(0.0)
    plan = node.controller.plan.copy()
    late = node.tick(0.6)[MPC_SETPOINTS]  # inputs now 0.6 s old: stale (the MPC's request)
    assert node.stale and late.source == "fallback"
    assert node.controller.plan[0] == pytest.approx(plan[3])
    assert np.abs(plan[3] - plan[1]).max() > 1e-6  # the plan moves: a shift by one would differ
