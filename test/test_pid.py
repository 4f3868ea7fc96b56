"""PI guide vane governor (the paper's comparison controller) and the pid_governor node."""

from __future__ import annotations

import numpy as np
import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.control.pid_governor import PidGovernor
from vshp_ros.models.optimal_speed import optimal_speed
from vshp_ros.models.steady_state import hydraulic_steady_state
from vshp_ros.nodes import pid_governor
from vshp_ros.nodes.base import MEASUREMENT, SETPOINTS

T = 0.02
G0 = 0.76


def governor(k_p=3.0, k_i=0.6) -> PidGovernor:
    return PidGovernor(k_p=k_p, k_i_per_s=k_i, g_min=0.1, g_max=1.3, rate_max_per_s=0.2, period_s=T, g_0=G0)


def test_no_error_keeps_the_stationary_opening():
    gov = governor()
    for _ in range(100):
        out = gov.step(0.985, 0.985)
    assert out.g_ref == G0 and gov.integral == 0.0


@pytest.mark.parametrize(("omega", "direction"), [(0.995, -1), (0.975, +1)])
def test_overspeed_closes_and_underspeed_opens_the_vane(omega, direction):
    gov = governor()
    first = gov.step(omega, 0.985).g_ref
    assert np.sign(first - G0) == direction
    # proportional part: 3 * 0.01 = 0.03 exceeds one rate-limited step (0.004), so it ramps
    assert abs(first - G0) == pytest.approx(0.2 * T)
    values = [gov.step(omega, 0.985).g_ref for _ in range(20)]
    assert np.all(np.sign(np.diff([first, *values])) == direction)


def test_small_errors_follow_the_pi_law():
    gov = governor()
    e = 1e-4
    out = [gov.step(0.985 + e, 0.985).g_ref for _ in range(3)]
    assert out[0] == pytest.approx(G0 - (3.0 * e + 0.6 * e * T))
    assert out[2] == pytest.approx(G0 - (3.0 * e + 0.6 * 3 * e * T))


def test_rate_limit_is_the_same_opening_and_closing_and_never_exceeded():
    gov = governor()
    rng = np.random.default_rng(7)
    prev = G0
    steps = []
    for _ in range(2000):
        g = gov.step(0.985 + rng.normal(0.0, 0.05), 0.985).g_ref
        steps.append(g - prev)
        prev = g
    steps = np.array(steps)
    assert np.abs(steps).max() <= 0.2 * T * (1 + 1e-12)
    assert steps.max() == pytest.approx(0.2 * T) and steps.min() == pytest.approx(-0.2 * T)


@pytest.mark.parametrize(("omega", "limit"), [(0.90, 1.3), (1.10, 0.1)])
def test_range_limits_and_anti_windup(omega, limit):
    gov = governor()
    for _ in range(int(60 / T)):  # a minute against the limit
        out = gov.step(omega, 0.985)
    assert out.g_ref == pytest.approx(limit) and out.range_limited and not out.integrating
    # the integral stopped growing at the limit: a free integral would hold 0.085 * 60 = 5.1
    assert 0 < abs(gov.integral) < 1.0
    # error reverses: the vane leaves the limit at once (a wound-up integral would hold it there)
    back = 0.985 - (omega - 0.985) * 0.2
    out = gov.step(back, 0.985)
    out = gov.step(back, 0.985)
    assert abs(out.g_ref - limit) == pytest.approx(2 * 0.2 * T)


def test_windup_would_hold_the_limit_without_the_anti_windup():
    """The reference behaviour the previous test guards against: with integration forced on,
    the integral grows for the whole minute and g* stays at the limit after the reversal."""
    gov = governor()
    for _ in range(int(60 / T)):
        gov.step(0.90, 0.985)
        gov.integral += (0.90 - 0.985) * T if gov.g_ref == 1.3 else 0.0
    out = gov.step(0.985 + 0.017, 0.985)
    assert out.g_ref == 1.3


def test_node_is_bumpless_holds_p_g0_and_declares_its_limits():
    scenario, cfg = resolve("gen-trip-pid")
    node = pid_governor.create(cfg, scenario)
    shared = cfg.shared()
    p = shared.plant
    omega0 = optimal_speed(p.rating.p_g0, p.optimal_speed)
    g0 = hydraulic_steady_state(p.rating.p_g0, omega0, p).g
    assert node.period_ticks == 2
    node.receive(MEASUREMENT, m.make(m.PLANT_MEASUREMENT, 0.0, g=g0, omega=omega0, p_g=p.rating.p_g0))
    sp = node.tick(0.0)[SETPOINTS]
    assert sp.g_ref == pytest.approx(g0, abs=1e-12)
    assert sp.p_g_ref == p.rating.p_g0 and sp.source == "pid"
    # the speed reference comes from the measured P_g (eq. 8): more power, higher omega*
    node.receive(MEASUREMENT, m.make(m.PLANT_MEASUREMENT, 0.02, g=g0, omega=omega0, p_g=1.0))
    assert node.tick(0.02)[SETPOINTS].g_ref > g0  # omega* (1.0) = 1.09 > omega: open
    assert node.hard_limits() == {"g_ref_min": 0.1, "g_ref_max": 1.3, "g_ref_rate_max_per_s": 0.2,
                                  "setpoint_period_s": 0.02}


def test_node_holds_g_ref_when_the_measurement_is_stale():
    scenario, cfg = resolve("gen-trip-pid")  # the baseline (beside the MPC: test_defense.py)
    node = pid_governor.create(cfg, scenario)
    node.receive(MEASUREMENT, m.make(m.PLANT_MEASUREMENT, 0.0, omega=0.95, p_g=0.8))
    g1 = node.tick(0.0)[SETPOINTS].g_ref
    g2 = node.tick(1.0)[SETPOINTS].g_ref
    assert g2 == g1 and node.diagnostics()["held_steps"] == 1


def closed_loop_eigenvalues(plant, p_g: float, omega: float, k_p: float, k_i: float) -> np.ndarray:
    """Small-signal speed loop at a stationary point with P_g held: hydraulics (1)-(3), rotor
    (4) and the PI law, x = [the hydraulic state (g, q, q_hr, h_st, ...), omega, integral]."""
    from vshp_ros.control import kalman_model as km

    hp = hydraulic_steady_state(p_g, omega, plant)
    lin = km.jacobians(hp.state(), np.array([hp.g, omega]), plant)
    two_h_w = 2 * plant.generator.h_s * omega
    n = len(hp.state())  # the hydraulic block, then omega and the integral
    a = np.zeros((n + 2, n + 2))
    a[:n, :n] = lin.a
    a[:n, n] = lin.b[:, 1] - k_p * lin.b[:, 0]  # g* = g0 - K_p dw - K_i integral
    a[:n, n + 1] = -k_i * lin.b[:, 0]
    a[n, :n] = lin.c[3] / two_h_w  # 2 H w dw/dt = P_m - P_g
    a[n, n] = lin.d[3, 1] / two_h_w
    a[n + 1, n] = 1.0
    return np.linalg.eigvals(a)


def governor_damping(ev: np.ndarray) -> float:
    """Damping ratio of the governor mode (oscillatory, above 0.3 rad/s); 1 when there is none."""
    osc = ev[(ev.imag > 1e-6) & (np.abs(ev) > 0.3)]
    assert len(osc) <= 1
    return float(-osc[0].real / abs(osc[0])) if len(osc) else 1.0


@pytest.mark.parametrize(("p_g", "omega"), [(0.8, 0.985), (1.0, 1.09), (0.6, 0.946)])
def test_configured_tuning_is_stable(cfg, shared, p_g, omega):
    from vshp_ros.settings.controllers import PidGovernorSettings

    own = cfg.node("pid_governor", PidGovernorSettings)
    ev = closed_loop_eigenvalues(shared.plant, p_g, omega, own.k_p, own.k_i_per_s)
    assert ev.real.max() < 0
    # the surge tank mode (~0.12 rad/s, damping 0.02-0.05, a plant property at constant power)
    osc = ev[ev.imag > 1e-6]
    surge = osc[np.abs(osc) < 0.3]
    assert len(surge) == 1 and 0.1 < abs(surge[0]) < 0.15
    # the first proposal, K_i = 1, leaves the governor mode at damping 0.34 at P_g = 1
    if p_g == 1.0:
        assert governor_damping(closed_loop_eigenvalues(shared.plant, p_g, omega, 3.0, 1.0)) < 0.4


@pytest.mark.parametrize(("p_g", "omega"), [(0.8, 0.985), (1.0, 1.09), (0.6, 0.946)])
def test_the_baseline_buys_its_surge_tank_margin_with_damping(cfg, shared, p_g, omega):
    """README, Results: the h_st rule picks K_p 6, K_i 0.6, whose governor mode is lightly damped
    (0.11-0.36), while Kundur's rule (K_p 3, K_i 0.6) is well damped (> 0.5) but peaks h_st at
    1.1043 on the load decrease."""
    from vshp_ros.settings.controllers import PidGovernorSettings

    own = cfg.node("pid_governor", PidGovernorSettings)
    baseline = governor_damping(closed_loop_eigenvalues(shared.plant, p_g, omega, own.k_p, own.k_i_per_s))
    kundur = governor_damping(closed_loop_eigenvalues(shared.plant, p_g, omega, 3.0, 0.6))
    assert baseline < 0.5 < kundur


def test_inverted_g_ref_range_is_rejected():
    from vshp_ros.settings.base import SettingsError

    scenario, cfg = resolve("steady", {"pid_governor.g_ref_min": 1.4})
    with pytest.raises(SettingsError, match=r"pid_governor\.g_ref_min"):
        pid_governor.create(cfg, scenario)
