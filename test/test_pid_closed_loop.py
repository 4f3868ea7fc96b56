"""The gen-trip-pid closed loop in-process: plant, PLL/power balance, KF, PID governor, VSG."""

from __future__ import annotations

import numpy as np
import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.nodes import base as topics
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.transport.inproc import LockstepRuntime

STATE_FIELDS = ("delta_f", "rocof", "g", "g_ref", "q", "q_hr", "h_st", "omega", "omega_ref", "p_g", "h_grid")


@pytest.fixture(scope="module")
def loop():
    scenario, cfg = resolve("gen-trip-pid")
    nodes = create_nodes(cfg, scenario)
    assert [n.name for n in nodes] == ["plant_simulator", "pll_estimator", "kalman_filter", "pid_governor",
                                       "vsg_controller"]
    series: dict[str, dict[int, object]] = {}

    def rec(topic, msg):
        if topic != topics.CLOCK:
            series.setdefault(topic, {})[m.stamp_ns(msg)] = msg

    tick = 0.01
    LockstepRuntime(nodes, tick, rec).run(int(round(scenario.duration_s / tick)))
    state = series[topics.STATE]
    ns = np.array(sorted(state))
    truth = {k: np.array([getattr(state[n], k) for n in ns]) for k in STATE_FIELDS}
    truth["t"] = ns * 1e-9
    return truth, series, {n.name: n for n in nodes}, cfg


def at(series, topic, field, ns):
    return np.array([getattr(series[topic][n], field) for n in ns])


def test_turbine_never_stalls_and_speed_recovers(loop):
    truth, *_ = loop
    assert truth["omega"].min() > 0.9  # 0.924 measured; stall would mean omega well below 0.7
    assert abs(truth["omega"][-1] - truth["omega_ref"][-1]) < 0.03


def test_hard_limits_hold(loop):
    truth, series, nodes, _ = loop
    sp = series[topics.SETPOINTS]
    g_ref = np.array([sp[n].g_ref for n in sorted(sp)])
    assert g_ref.min() >= 0.1 and g_ref.max() <= 1.3
    assert np.abs(np.diff(g_ref)).max() <= 0.2 * 0.02 * (1 + 1e-9)
    assert np.abs(np.diff(g_ref)).max() == pytest.approx(0.004)  # the governor did hit its rate limit
    assert all(s.source == "pid" and s.p_g_ref == 0.8 for s in sp.values())
    assert truth["p_g"].min() >= 0.0 and truth["p_g"].max() <= 1.0
    assert nodes["vsg_controller"].diagnostics()["saturated_steps"] > 0  # the VSG did reach P_g = 1


def test_frequency_dip_and_recovery(loop):
    truth, *_ = loop
    peak = np.abs(truth["delta_f"]).max()
    assert 0.02 < peak < 0.07  # 4.96 % measured: half of G2 lost in an all-hydro grid
    # the other units' permanent droop (R_p 0.08 on the 3250 MVA left) with the VSHP at P_g = 1:
    expected = -0.08 * 350 * (1.0 - 0.2) / 3250
    assert truth["delta_f"][-1] == pytest.approx(expected, rel=0.1)


def test_estimators_track_the_plant(loop):
    truth, series, nodes, _ = loop
    kf = series[topics.KALMAN]
    ns = np.array(sorted(kf))
    idx = np.searchsorted(np.round(truth["t"] * 1e9).astype(np.int64), ns)
    for name in ("g", "q", "q_hr", "h_st"):
        err = at(series, topics.KALMAN, name, ns) - truth[name][idx]
        assert np.sqrt(np.mean(err**2)) < 1e-4, name
    fr = series[topics.FREQUENCY]
    ns = np.array(sorted(fr))
    late = truth["t"] >= 0.5
    assert np.abs(at(series, topics.FREQUENCY, "delta_f", ns) - truth["delta_f"])[late].max() < 5e-4
    # power balance: eq. (7) against the truth 2 H_g,v ROCOF - P_g (D_m = 0); the 4 s ROCOF
    # filter lags the governors' slow recovery of P_pb (0.012 at t = 60 s, 3e-4 at the end)
    pb = at(series, topics.POWER_BALANCE, "p_pb", ns)
    true_pb = 2 * truth["h_grid"] * truth["rocof"] - truth["p_g"]
    assert np.abs(pb - true_pb)[truth["t"] >= 60].max() < 0.02
    assert np.abs(pb - true_pb)[truth["t"] >= 110].max() < 1e-3
    assert pb[0] == pytest.approx(-0.8)
    h_after = (25.35 - 6.5 / 2) * 900 / 350
    assert nodes["pll_estimator"].diagnostics()["h_grid"] == pytest.approx(h_after)
    assert truth["h_grid"][-1] == pytest.approx(h_after)
