"""The paper's results, reproduced in-process (issue 3, item 4).

Each scenario of the paper runs once per test session (about 5-20 s each) through the same
`orchestrator.run` users call; the assertions read its timeseries and metrics.
"""

from __future__ import annotations

import numpy as np
import pytest

from vshp_ros.orchestrator import RunRequest, run

PAPER_SCENARIOS = ("load-step-1pct", "load-step-4pct", "load-step-tight-omega", "load-step-tighter-omega",
                   "gen-trip-mpc", "gen-trip-pid")


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    return {name: run(RunRequest(scenario=name, out=out / name, plots=False)) for name in PAPER_SCENARIOS}


def mean_rate(ts, col, t0, t1):
    """Average d(col)/dt over [t0, t1]."""
    return (ts.at(col, t1) - ts.at(col, t0)) / (t1 - t0)


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_hard_constraints_are_never_violated(runs, name):
    v = runs[name].metrics["violations"]
    assert v["g_ref_range"] == 0.0
    assert v["g_ref_rate_per_s"] == 0.0
    assert v["p_g_range"] == 0.0
    assert v["p_g_ref_range"] == 0.0
    ts = runs[name].timeseries
    assert np.all(ts["g_ref"] >= 0.1 - 1e-12) and np.all(ts["g_ref"] <= 1.3 + 1e-12)
    assert np.all(ts["p_g"] >= -1e-12) and np.all(ts["p_g"] <= 1 + 1e-12)


@pytest.mark.parametrize("name", [n for n in PAPER_SCENARIOS if "mpc" in n or "load" in n])
def test_mpc_rate_limit_holds_per_step(runs, name):
    assert runs[name].metrics["violations"]["max_abs_dg_ref"] <= 0.04 + 1e-12
    assert runs[name].metrics["mpc"]["failures"] == 0


def test_one_percent_droop_takes_the_load_step_on_the_vshp(runs):
    p = runs["load-step-1pct"].metrics["paper"]
    assert -0.45 <= p["p_g_change_at_2s"] <= -0.33  # paper: P_g falls about 0.4 pu within 2 s
    assert 0.35 <= p["peak_abs_delta_f_pct"] <= 0.50  # paper: peak frequency about 0.4 %


def test_four_percent_droop_gives_about_three_times_the_frequency_deviation(runs):
    ratio = (runs["load-step-4pct"].metrics["paper"]["peak_abs_delta_f_pct"]
             / runs["load-step-1pct"].metrics["paper"]["peak_abs_delta_f_pct"])
    assert 2.2 <= ratio <= 3.5
    assert (runs["load-step-4pct"].metrics["paper"]["p_g_change_at_2s"]
            > runs["load-step-1pct"].metrics["paper"]["p_g_change_at_2s"])  # less P_g reduction


def test_guide_vane_runs_at_its_rate_limit_then_slows_as_h_st_nears_its_limit(runs):
    ts = runs["load-step-1pct"].timeseries
    sp = ts["g_ref_cmd"][::20]  # one value per MPC step (0.2 s)
    steps = np.diff(sp[:30])
    assert np.all(steps[:3] == pytest.approx(-0.04, abs=1e-9))  # closing at the limit first
    h_high = np.flatnonzero(ts["h_st"] > 1.08)
    assert h_high.size, "h_st must approach its 1.1 limit"
    assert np.max(np.abs(steps[3:])) < 0.04 or np.min(np.abs(steps[3:15])) < 0.03  # then slower


def test_surge_tank_stays_at_or_below_its_limit(runs):
    for name in ("load-step-1pct", "load-step-4pct", "load-step-tight-omega", "gen-trip-mpc"):
        m = runs[name].metrics
        assert m["paper"]["h_st_max"] <= 1.1 + 0.005, name
        assert m["mpc"]["slack_max"]["h_st"] < 0.005, name


def test_guide_vane_opens_faster_after_60_s_than_it_closed_at_0_s(runs):
    ts = runs["load-step-1pct"].timeseries
    closing = -mean_rate(ts, "g", 0.0, 3.0)
    opening = mean_rate(ts, "g", 60.0, 63.0)
    assert closing > 0 and opening > closing


def test_the_papers_tight_speed_limits_hold(runs):
    """Case 3, omega in [0.85, 1.10]: in this plant the guide vane alone keeps omega inside, so
    P_g* stays near 0.8 (README: the paper's overshoot comes from its MPC's model error)."""
    p = runs["load-step-tight-omega"].metrics["paper"]
    assert p["omega_min"] >= 0.85 - 0.005 and p["omega_max"] <= 1.10 + 0.005


def test_speed_limits_the_hydraulics_cannot_hold_move_the_power_reference(runs):
    """omega in [0.90, 1.05]: the vane alone cannot keep omega inside, so the MPC moves P_g*
    (up against overspeed after the load drop, down against underspeed after t = 60 s) and
    holds the upper limit."""
    tight, wide = runs["load-step-tighter-omega"], runs["load-step-1pct"]
    p_g_ref = tight.timeseries["p_g_ref_cmd"]
    assert np.max(np.abs(p_g_ref - 0.8)) > 0.03  # the MPC moves P_g* away from 0.8
    assert np.max(p_g_ref[tight.timeseries.t < 60]) > 0.8  # up while overspeeding
    assert np.max(np.abs(wide.timeseries["p_g_ref_cmd"] - 0.8)) < 0.01  # and only where it must
    assert tight.metrics["paper"]["omega_max"] <= 1.05 + 0.005
    assert wide.metrics["paper"]["omega_max"] > 1.05 + 0.02  # without the limit omega goes higher


def test_after_the_unit_loss_the_mpc_opens_faster_and_the_turbine_never_stalls(runs):
    mpc, pid = runs["gen-trip-mpc"].timeseries, runs["gen-trip-pid"].timeseries
    assert mean_rate(mpc, "g", 0.0, 10.0) > mean_rate(pid, "g", 0.0, 10.0)
    for ts in (mpc, pid):
        assert np.min(ts["omega"]) > 0.8  # far from a stall
    # Both open at the same 0.2 pu/s rate limit for the first 3 s, the MPC a 200 ms step later
    # than the 20 ms PID: the first dip is the same within 0.005 (README), and the MPC holds the
    # speed closer to its optimum over the run (the paper: "less deviation in omega").
    assert np.min(mpc["omega"]) >= np.min(pid["omega"]) - 0.005
    speed_error = {n: np.trapezoid(np.abs(ts["omega"] - ts["omega_ref"]), ts.t) for n, ts in
                   (("mpc", mpc), ("pid", pid))}
    assert speed_error["mpc"] < 0.9 * speed_error["pid"]


def test_kalman_estimates_are_close_and_g_nearly_exact(runs):
    rmse = runs["load-step-1pct"].metrics["kalman_rmse"]
    assert rmse["g"] < 1e-4
    for state in ("q", "q_hr", "h_st"):
        assert rmse[state] < 5e-3, state


def test_the_closed_loop_holds_the_stationary_point(tmp_path):
    """No disturbance: MPC, KF, PLL and VSG leave the plant where it started."""
    res = run(RunRequest(scenario="steady", out=tmp_path / "steady", plots=False, duration_s=20.0))
    for name, e in res.metrics["extremes"].items():
        if name in ("delta_f", "g", "q", "q_hr", "h_st", "omega", "p_g", "p_m"):
            assert e["max"] - e["min"] < 1e-6, name
    assert res.metrics["mpc"]["failures"] == 0
