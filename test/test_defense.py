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
