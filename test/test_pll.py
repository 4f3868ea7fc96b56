"""Type-2 PLL on the voltage angle, the power-balance estimator of eq. (7), pll_estimator node."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.control.pll import TypeTwoPll, pll_gains, wrap_angle
from vshp_ros.control.power_balance import PowerBalanceEstimator
from vshp_ros.nodes import pll_estimator
from vshp_ros.nodes.base import EVENTS, FREQUENCY, MEASUREMENT, POWER_BALANCE, VOLTAGE
from vshp_ros.settings.estimator import PllEstimatorSettings

T = 0.01
F0 = 50.0
W0 = 2 * math.pi * F0  # rad/s per pu of frequency


@pytest.fixture(scope="module")
def est(cfg) -> PllEstimatorSettings:
    return cfg.node("pll_estimator", PllEstimatorSettings)


def make_pll(est) -> TypeTwoPll:
    return TypeTwoPll(pll_gains(est.pll.bandwidth_rad_s, est.pll.damping, est.period_s), est.period_s, F0)


def track(pll: TypeTwoPll, theta: np.ndarray) -> np.ndarray:
    """Feed wrapped angle samples to the PLL; returns rows (delta_f estimate, rocof estimate)."""
    out = []
    for th in theta:
        o = pll.step(wrap_angle(th))
        out.append((o.delta_f, o.rocof))
    return np.array(out)


def times(n: int) -> np.ndarray:
    return np.arange(n) * T


@pytest.mark.parametrize(("bandwidth", "damping"), [(15.0, 1.0), (10.0, 0.707), (25.0, 1.5)])
def test_gains_place_the_discrete_poles_at_exp_sT(bandwidth, damping):
    g = pll_gains(bandwidth, damping, T)
    poles = np.roots([1.0, T * g.k_p + T * T * g.k_i - 2.0, 1.0 - T * g.k_p])
    s = np.roots([1.0, 2 * damping * bandwidth, bandwidth**2])
    assert sorted(poles, key=lambda z: (z.real, z.imag)) == pytest.approx(
        sorted(np.exp(s * T), key=lambda z: (z.real, z.imag)), abs=1e-12)
    # and the loop really has those poles: the phase error of a frequency step decays at that rate
    pll = TypeTwoPll(g, T, F0)
    pll.reset(0.0)
    errors = [pll.step(W0 * 1e-3 * T * k).phase_error for k in range(1, 400)]
    assert abs(errors[-1]) < 1e-12 * abs(max(errors, key=abs)) + 1e-15


def test_frequency_step_is_tracked_with_bounded_overshoot_and_no_steady_error(est):
    t = times(300)  # 0.1 Hz step at t = 0.5 s: the angle ramps from then on
    out = track(make_pll(est), W0 * 2e-3 * np.maximum(t - 0.5, 0.0))
    assert np.all(out[:50, 0] == 0.0)
    # critically damped type-2 loop: overshoot of the zero, about 14 % (bound 20 %)
    assert out[:, 0].max() < 1.2 * 2e-3
    assert out[:, 0].max() > 2e-3  # type 2: it must overshoot to remove the phase error
    assert np.abs(out[150:, 0] - 2e-3).max() < 1e-7  # 1 s after the step
    assert np.abs(out[150:, 1]).max() < 1e-6  # ROCOF back to zero


def test_frequency_ramp_is_tracked_and_the_rocof_converges(est):
    t = times(400)
    rate = -5e-3  # pu/s (0.25 Hz/s), a large grid ROCOF
    ramp = rate * t
    out = track(make_pll(est), W0 * rate * t**2 / 2)
    err = out[:, 0] - ramp
    assert np.abs(err).max() < 2e-4  # transient while it locks onto the ramp
    assert np.abs(err[100:]).max() < 1e-7  # type 2: no steady-state error on a ramp
    assert np.abs(out[100:, 1] - rate).max() < 1e-6


def test_tracks_through_many_angle_wraps(est):
    t = times(500)  # 1.5 Hz off from t = 0.2 s: the angle wraps every 0.67 s
    out = track(make_pll(est), W0 * 0.03 * np.maximum(t - 0.2, 0.0))
    assert np.abs(out[200:, 0] - 0.03).max() < 1e-7


def test_wrap_angle():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_power_balance_in_steady_state_is_minus_p_g(shared, est):
    pb = est.power_balance
    bal = PowerBalanceEstimator(shared.h_grid_v, 0.0, pb.omega_f_rad_s, pb.omega_fdot_rad_s, T)
    out = bal.step(0.8, 0.0, 0.0)
    assert out.p_pb == -0.8
    assert out.h_grid == pytest.approx(25.35 * 900 / 350)


@pytest.mark.parametrize("d_m", [0.0, 8.0])
def test_power_balance_recovers_a_known_imbalance(est, d_m):
    """Swing equation on the VSHP base, 2 H dDf/dt = P_g + P_pb - D_m Df, with P_pb stepping
    from -P_g to -P_g - 0.01 at t = 0; angle -> PLL -> eq. (7) must return that P_pb."""
    h, p_g, p_pb = 65.0, 0.8, -0.81
    pb = est.power_balance
    pll = make_pll(est)
    bal = PowerBalanceEstimator(h, d_m, pb.omega_f_rad_s, pb.omega_fdot_rad_s, T)
    theta, df, estimates = 0.0, 0.0, []
    for _ in range(int(60 / T)):
        o = pll.step(wrap_angle(theta))
        estimates.append(bal.step(p_g, o.delta_f, o.rocof).p_pb)
        sub = 20  # integrate the swing equation finely within the period
        for _ in range(sub):
            rate = (p_g + p_pb - d_m * df) / (2 * h)
            theta += W0 * (df + 0.5 * rate * T / sub) * T / sub
            df += rate * T / sub
    estimates = np.array(estimates)
    assert estimates[0] == pytest.approx(-p_g)
    # the estimate settles on the true imbalance once the 4 s ROCOF filter has
    assert estimates[-1] == pytest.approx(p_pb, abs=2e-4)
    assert np.abs(estimates[int(40 / T):] - p_pb).max() < 2e-3
    # and approaches it from -P_g, never overshooting by more than the filter lag allows
    assert estimates.min() > p_pb - 2e-3


def test_node_starts_in_steady_state_and_takes_the_tso_inertia_from_events():
    scenario, cfg = resolve("gen-trip-pid")
    node = pll_estimator.create(cfg, scenario)
    shared = cfg.shared()
    assert node.period_ticks == 1
    meas = m.make(m.PLANT_MEASUREMENT, 0.0, g=0.76, h_st=0.96, h=0.95, p_m=0.8, omega=0.985, p_g=0.8)
    node.receive(VOLTAGE, m.make(m.VOLTAGE_PHASOR, 0.0, magnitude=1.0, angle=0.0))
    node.receive(MEASUREMENT, meas)
    out = node.tick(0.0)
    assert out[FREQUENCY].delta_f == 0.0 and out[FREQUENCY].rocof == 0.0
    assert out[POWER_BALANCE].p_pb == pytest.approx(-0.8)
    assert out[POWER_BALANCE].h_grid == pytest.approx(shared.h_grid_v)
    node.receive(EVENTS, m.make(m.GRID_EVENT, 0.01, kind="unit_trip", target="G2", value=350.0,
                                fraction=0.5, h_grid=50.0))
    node.receive(VOLTAGE, m.make(m.VOLTAGE_PHASOR, 0.01, magnitude=1.0, angle=0.0))
    out = node.tick(0.01)
    assert out[POWER_BALANCE].h_grid == 50.0
    assert node.diagnostics()["h_grid_updates"] == 1


def test_node_holds_its_estimate_when_no_new_angle_arrives():
    scenario, cfg = resolve("steady")
    node = pll_estimator.create(cfg, scenario)
    meas = m.make(m.PLANT_MEASUREMENT, 0.0, p_g=0.8, omega=0.985)
    node.receive(MEASUREMENT, meas)
    for k in range(5):  # a 0.5 Hz offset ramping the angle
        node.receive(VOLTAGE, m.make(m.VOLTAGE_PHASOR, k * T, magnitude=1.0, angle=W0 * 0.01 * k * T))
        first = node.tick(k * T)[FREQUENCY].delta_f
    again = node.tick(5 * T)[FREQUENCY].delta_f  # same voltage sample as before
    assert again == first
    assert node.diagnostics()["held_steps"] == 1
