"""Defense in depth (issue 14), node level: inputs held one by one, the fallback governor and
its bumpless transfers, and the unit's protection."""

from __future__ import annotations

import math

import numpy as np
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


# -- item 4: protection ---------------------------------------------------------------------
def _spoofed_plant(plant, t_end):
    """Drive the plant as the issue's spoofer does: g* = 1.3, P_g* = 1, converter command 0,
    stamped one tick ahead; returns the outputs up to the trip's stop (ProtectionTrip)."""
    from vshp_ros.models.protection import ProtectionTrip

    outs = []
    k = 0
    while True:
        t = k * plant.tick_s
        plant.receive(SETPOINTS, m.make(m.SETPOINTS, t + plant.tick_s, p_g_ref=1.0, g_ref=1.3, source="mpc"))
        plant.receive(VSG_COMMAND, m.make(m.CONVERTER_COMMAND, t + plant.tick_s, p_g_cmd=0.0))
        try:
            outs.append((t, plant.tick(t)))
        except ProtectionTrip as err:
            return outs, err
        k += 1
        assert t < t_end, "no trip"


def test_the_spoofer_s_runaway_trips_overspeed_closes_the_vane_and_trips_the_converter():
    from vshp_ros.nodes.base import PROTECTION

    plant, _ = _plant()
    prot = plant.protection
    outs, err = _spoofed_plant(plant, 60.0)
    trip = err.trip
    assert trip.relay == "overspeed" and trip.value > prot.overspeed_trip == trip.limit
    assert f"t = {trip.t:.3f} s" in str(err) and "omega = " in str(err) and "overspeed" in str(err)
    # the stop comes record_after_trip_s after the trip, the data up to it was published
    assert outs[-1][0] == pytest.approx(trip.t + prot.record_after_trip_s - plant.tick_s, abs=1.5 * plant.tick_s)
    events = [o[PROTECTION] for _, o in outs if PROTECTION in o]
    assert len(events) == 1 and events[0][0].kind == "trip" and events[0][0].reason == "overspeed"
    after = [(t, o[STATE]) for t, o in outs if t > trip.t + 1e-9]
    assert all(s.p_g_cmd == 0.0 and s.p_g_ref == 0.0 for _, s in after)  # converter tripped
    g_refs = [s.g_ref for _, s in after]
    rate = prot.emergency_closing_rate_per_s
    for (t, s) in after:  # the vane closes at the emergency rate down to the closed end stop
        assert s.g_ref == pytest.approx(max(0.1, trip.state["g_ref"] - rate * (t - trip.t)), abs=1e-9)
    assert g_refs[-1] < g_refs[0] and after[-1][1].g < trip.state["g"]
    assert plant.diagnostics()["protection_trip"]["relay"] == "overspeed"


@pytest.mark.parametrize(("key", "relay"), [("underspeed_trip", "underspeed"), ("h_st_min_trip", "surge_tank_low"),
                                            ("h_st_max_trip", "surge_tank_high")])
def test_each_relay_trips_at_its_configured_value(key, relay):
    from vshp_ros.models.protection import check_trip

    plant, _ = _plant()
    s = plant.protection
    state = {"omega": 1.0, "h_st": 1.0}
    if relay == "underspeed":
        state["omega"] = s.underspeed_trip - 1e-6
    elif relay == "surge_tank_low":
        state["h_st"] = s.h_st_min_trip - 1e-6
    else:
        state["h_st"] = s.h_st_max_trip + 1e-6
    assert check_trip(1.0, state["omega"], state["h_st"], s)[0] == relay
    assert check_trip(1.0, 1.0, 1.0, s) is None


def test_protection_off_lets_the_spoofer_run_away_as_before():
    from vshp_ros.models.plant import OMEGA

    plant, _ = _plant({"plant_simulator.protection.enabled": False})
    with pytest.raises(AssertionError, match="no trip"):
        _spoofed_plant(plant, 15.0)
    assert plant.trip is None and plant.x[OMEGA] > plant.protection.overspeed_trip


@pytest.mark.parametrize(("state", "value"), [("omega", 0.0), ("omega", -0.01), ("g", -1e-3), ("h_st", -0.1)])
def test_a_non_physical_state_stops_the_run_like_a_non_finite_one(state, value):
    from vshp_ros.errors import NumericalInstability
    from vshp_ros.models import plant as pm

    plant, _ = _plant({"plant_simulator.protection.enabled": False})
    plant.tick(0.0)
    plant.x[{"omega": pm.OMEGA, "g": pm.G, "h_st": pm.H_ST}[state]] = value
    with pytest.raises(NumericalInstability, match=f"'{state}' became {value:g} at t = 0.010 s.*non-physical"):
        plant._protect(0.01)  # what PlantSimulator.step checks after every integration step


def test_an_in_process_run_that_trips_fails_with_exit_1_naming_the_trip_and_keeps_the_data(tmp_path):
    import json

    from test_bad_input import vshp

    out = tmp_path / "run"
    res = vshp("run", "load-step-1pct", "--out", str(out), "--duration", "20", "-q",
               "--set", "plant_simulator.protection.overspeed_trip=1.05")
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stderr
    assert "protection trip: overspeed (omega = 1.05" in res.stderr and "at t = " in res.stderr, res.stderr
    kept = tmp_path / "run.partial"
    failure = json.loads((kept / "failure.json").read_text())
    assert failure["error"] == "ProtectionTrip" and failure["ticks_recorded"] > 0
    import csv

    with open(kept / "timeseries.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["p_g_cmd"]) == 0.0 and max(float(r["omega"]) for r in rows) > 1.05


# -- item 2: the local governor beside the MPC -----------------------------------------------
def test_the_supervisor_transfers_on_stale_setpoints_and_returns_only_after_the_healthy_time():
    from vshp_ros.control.fallback import FALLBACK, MPC, Supervisor

    sup = Supervisor(timeout_s=0.5, max_failed=3, healthy_s=5.0)
    for k in range(10):  # healthy: a solved step every 0.2 s
        t = 0.2 * k
        sup.diagnostics(round(t * 1e9), "solved")
        assert sup.update(t, t, t) is None
    assert sup.update(2.3, 1.8, 1.8) is None  # 0.5 s: not yet
    tr = sup.update(2.32, 1.8, 1.8)
    assert tr is not None and tr.to == FALLBACK and tr.reason == "setpoints_stale" and tr.value == pytest.approx(0.52)
    assert sup.mode == FALLBACK
    # back: fresh and solved again from 3.0 s, but a failure at 5.0 s restarts the healthy time
    t_back = None
    for k in range(15, 80):
        t = 0.2 * k
        sup.diagnostics(round(t * 1e9), "fallback_failed" if k == 25 else "solved")
        tr = sup.update(t, t, t)
        if tr is not None:
            t_back = t
            break
    assert t_back == pytest.approx(5.2 + 5.0) and sup.mode == MPC and tr.reason == "healthy"
    assert sup.t_fallback_s == pytest.approx(t_back - 2.32)


def test_the_supervisor_transfers_after_n_failed_solves_and_when_the_diagnostics_stop():
    from vshp_ros.control.fallback import Supervisor

    sup = Supervisor(timeout_s=0.5, max_failed=3, healthy_s=5.0)
    for k, status in enumerate(["solved", "fallback_failed", "late", "solved", "fallback_failed", "fallback_late"]):
        t = 0.2 * k
        sup.diagnostics(round(t * 1e9), status)
        assert sup.update(t, t, t) is None  # never 3 in a row yet
    sup.diagnostics(round(1.2e9), "fallback_stale")
    tr = sup.update(1.2, 1.2, 1.2)
    assert tr.reason == "failed_solves" and tr.value == 3
    sup = Supervisor(timeout_s=0.5, max_failed=3, healthy_s=5.0)
    sup.diagnostics(0, "solved")
    assert sup.update(0.4, 0.4, 0.0) is None
    assert sup.update(0.52, 0.52, 0.0).reason == "diagnostics_stale"  # setpoints without diagnostics


def test_the_pi_tracking_the_applied_g_ref_moves_on_from_it_without_a_bump():
    from vshp_ros.control.pid_governor import PidGovernor

    gov = PidGovernor(k_p=6.0, k_i_per_s=0.6, g_min=0.1, g_max=1.3, rate_max_per_s=0.2, period_s=0.02, g_0=0.76)
    e = 0.003
    gov.track(0.41, 0.985 + e, 0.985)  # the MPC had g* = 0.41 applied
    assert gov.g_ref == 0.41
    out = gov.step(0.985 + e, 0.985)  # the same error: only the integral moves, by K_i e T
    assert out.g_ref == pytest.approx(0.41 - 0.6 * e * 0.02, abs=1e-12)


def test_the_applied_rate_guard_passes_mpc_steps_and_limits_a_step_after_a_ramp():
    from vshp_ros.control.fallback import AppliedRateGuard

    guard = AppliedRateGuard(0.2, 0.2)
    g = 0.76
    for k in range(10):  # the MPC's 0.04 steps 0.2 s apart, re-sent every 20 ms: unchanged
        for j in range(10):
            assert guard.apply(0.2 * k + 0.02 * j, g) == g
        g -= 0.04
    assert guard.limited == 0
    guard = AppliedRateGuard(0.2, 0.2)
    for j in range(10):  # the PI ramps down at 0.2 pu/s for 0.2 s
        guard.apply(0.02 * j, 0.76 - 0.004 * j)
    # then the MPC asks 0.04 up 20 ms later: only 0.004 may be applied
    assert guard.apply(0.2, 0.76 - 0.036 + 0.04) == pytest.approx(0.76 - 0.036 + 0.004)


def _closed_loop(scenario, seconds, stop=None, overrides=None, patch=None):
    """A lockstep run with the MPC stopped over `stop` = (t_stop, t_resume or None); every message."""
    from vshp_ros.nodes.faults import stop_node
    from vshp_ros.nodes.registry import create_nodes
    from vshp_ros.results import Recorder
    from vshp_ros.transport.inproc import LockstepRuntime

    sc, cfg = resolve(scenario, overrides)
    nodes = create_nodes(cfg, sc)
    if patch is not None:
        patch(nodes)
    if stop is not None:
        nodes = stop_node(nodes, "mpc_controller", *stop)
    msgs: dict[str, list] = {}
    rec = Recorder()

    def keep(topic, msg):
        msgs.setdefault(topic, []).append(msg)
        rec(topic, msg)

    LockstepRuntime(nodes, 0.01, keep).run(int(round(seconds / 0.01)))
    return {n.name: n for n in nodes}, msgs, rec


def _assert_rate_held(setpoints, rate=0.2, window=0.2):
    """The applied g*: a change within rate x time since the g* in force was set, and within
    rate x window over any window."""
    t = np.array([m.stamp_ns(s) * 1e-9 for s in setpoints])
    g = np.array([s.g_ref for s in setpoints])
    t_set, g_set = t[0], g[0]
    for ti, gi in zip(t[1:], g[1:], strict=True):
        if gi != g_set:
            assert abs(gi - g_set) <= rate * (ti - t_set) * (1 + 1e-9) + 1e-12, (ti, gi, g_set)
            t_set, g_set = ti, gi
    for i in range(len(t)):
        near = (t > t[i] - window + 1e-9) & (t <= t[i])
        assert np.ptp(g[near]) <= rate * window * (1 + 1e-9) + 1e-12, t[i]


def test_the_mpc_stopped_for_5_s_in_lockstep_the_governor_takes_over_bumplessly_and_hands_back():
    from vshp_ros.nodes.base import GOVERNOR_EVENTS, MPC_SETPOINTS

    nodes, msgs, rec = _closed_loop("load-step-1pct", 30.0, stop=(5.0, 10.0))
    gov = nodes["pid_governor"]
    fb = gov.diagnostics()["fallback"]
    events = [e for batch in msgs[GOVERNOR_EVENTS] for e in (batch if isinstance(batch, list) else [batch])]
    assert [(e.kind, e.reason) for e in events] == [("to_fallback", "setpoints_stale"), ("to_mpc", "healthy")]
    t_off, t_on = (m.stamp_ns(e) * 1e-9 for e in events)
    last_request = max(m.stamp_ns(s) * 1e-9 for s in msgs[MPC_SETPOINTS] if m.stamp_ns(s) * 1e-9 < 5.0)
    # within the configured time (0.5 s) of the last request, at the governor's next step
    assert last_request + gov.timeout_s < t_off <= last_request + gov.timeout_s + gov.period_s + 1e-9
    assert t_on >= 10.0 + 5.0 - 1e-9  # healthy for 5 s after it resumed
    assert fb["transfers"] == 2 and fb["time_in_fallback_s"] == pytest.approx(t_on - t_off)
    sp = msgs[SETPOINTS]
    sources = {s.source for s in sp if t_off <= m.stamp_ns(s) * 1e-9 < t_on}
    assert sources == {"fallback"}
    assert {s.source for s in sp if m.stamp_ns(s) * 1e-9 < t_off or m.stamp_ns(s) * 1e-9 >= t_on} == {"mpc"}
    _assert_rate_held(sp)  # the g* rate limit holds across both switches
    # bumpless: the first fallback g* is the applied one moved by at most one PI step
    before = [s for s in sp if m.stamp_ns(s) * 1e-9 < t_off][-1]
    first = next(s for s in sp if m.stamp_ns(s) * 1e-9 >= t_off)
    assert abs(first.g_ref - before.g_ref) <= 0.2 * 0.02 + 1e-12 and first.p_g_ref == before.p_g_ref
    # the MPC's first step after it resumed starts from the applied setpoint, not its own last
    mpc_after = next(s for s in msgs[MPC_SETPOINTS] if m.stamp_ns(s) * 1e-9 >= 10.0)
    applied = [s for s in sp if m.stamp_ns(s) < m.stamp_ns(mpc_after)][-1]
    assert abs(mpc_after.g_ref - applied.g_ref) <= 0.04 + 1e-12
    assert nodes["mpc_controller"].diagnostics()["resynced_steps"] > 0
    # P_g kept following the VSG, omega stayed within [0.9, 1.1]
    states = rec.topics[STATE]
    cmd = [f["p_g_cmd"] for s, f in states if t_off * 1e9 <= s < t_on * 1e9]
    assert np.ptp(cmd) > 1e-3
    omega = [f["omega"] for _, f in states]
    assert min(omega) >= 0.9 and max(omega) <= 1.1


def test_failed_solves_hand_control_to_the_governor():
    from vshp_ros.control.mpc.solvers import SolveResult

    def failing(nodes):
        mpc = next(n for n in nodes if n.name == "mpc_controller")
        solve = mpc.controller.path.solve
        t_box = {"n": 0}

        def maybe_fail(data):
            t_box["n"] += 1
            if 10 <= t_box["n"] < 20:  # steps 10..19 (t = 1.8 .. 3.6 s) fail
                return SolveResult(None, "failed", 0, 0.0, 0.0, float("nan"))
            return solve(data)

        mpc.controller.path.solve = maybe_fail

    nodes, msgs, _ = _closed_loop("load-step-1pct", 12.0, patch=failing)
    events = nodes["pid_governor"].diagnostics()["fallback"]["events"]
    assert events[0]["reason"] == "failed_solves" and events[0]["t"] == pytest.approx(1.8 + 0.4)
    assert events[1]["to"] == "mpc" and events[1]["t"] == pytest.approx(3.8 + 5.0, abs=0.03)
    _assert_rate_held(msgs[SETPOINTS])


def test_without_the_fallback_a_stopped_mpc_freezes_the_setpoint_as_before():
    nodes, msgs, _ = _closed_loop("load-step-1pct", 8.0, stop=(2.0, None),
                                  overrides={"pid_governor.fallback.enabled": False})
    assert nodes["pid_governor"].diagnostics()["fallback"]["transfers"] == 0
    assert max(m.stamp_ns(s) * 1e-9 for s in msgs[SETPOINTS]) <= 1.8 + 0.5 + 1e-9  # then nothing: stale
    assert SETPOINTS in nodes["plant_simulator"].stale


def test_the_pid_baseline_is_the_governor_alone():
    from vshp_ros.nodes.registry import node_names

    sc, _ = resolve("gen-trip-pid")
    assert "mpc_controller" not in node_names(sc) and "pid_governor" in node_names(sc)
    sc, _ = resolve("gen-trip-mpc")
    names = node_names(sc)
    assert names.index("mpc_controller") < names.index("pid_governor") < names.index("vsg_controller")


# -- item 5: stale inputs and a governor left in control are errors, and exit 4 ----------------
def test_a_run_with_an_input_stale_past_its_limit_completes_and_exits_4_naming_it(tmp_path):
    import json

    from test_bad_input import vshp

    out = tmp_path / "run"
    # the plant's staleness window shorter than the governor's 20 ms period: its setpoints go stale
    res = vshp("run", "load-step-1pct", "--out", str(out), "--duration", "2", "-q", "--no-plots",
               "--set", "plant_simulator.stale_after_periods=1")
    assert res.returncode == 4, res.stderr
    assert "vshp: error: plant_simulator: input /vshp/setpoints was stale past its limit (0.01 s)" in res.stderr
    metrics = json.loads((out / "metrics.json").read_text())  # the outputs are complete
    deg = metrics["degraded"]
    assert deg["degraded"] and deg["stale_inputs"][0]["node"] == "plant_simulator"
    res = vshp("run", "load-step-1pct", "--out", str(tmp_path / "ok"), "--duration", "2", "-q", "--no-plots")
    assert res.returncode == 0 and "vshp: error" not in res.stderr, res.stderr
    assert json.loads((tmp_path / "ok" / "metrics.json").read_text())["degraded"]["degraded"] is False


def test_a_run_ending_with_the_governor_in_control_is_degraded_and_one_handed_back_is_not():
    from vshp_ros.health import degraded
    from vshp_ros.stats import node_metrics

    for stop, expect in (((2.0, None), True), ((2.0, 4.0), False)):
        nodes, _, _ = _closed_loop("load-step-1pct", 12.0, stop=stop)
        metrics = {"nodes": {n: node_metrics(node.diagnostics(), node.step_times_ms) for n, node in nodes.items()}}
        deg = degraded(metrics, nodes.values())
        fallback_reason = any("in control at the end" in r for r in deg["reasons"])
        assert fallback_reason is expect, deg["reasons"]
        if expect:
            assert deg["degraded"] and deg["fallback"]["in_control_at_end"] == "fallback"
