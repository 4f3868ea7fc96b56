"""The paper's results, reproduced in-process (issue 3, item 4).

Each scenario of the paper runs once per test session (about 5-20 s each) through the same
`orchestrator.run` users call; the assertions read its timeseries and metrics.
"""

from __future__ import annotations

import numpy as np
import pytest

from vshp_ros.orchestrator import RunRequest, run
from vshp_ros.paper import compare, soft_limits

PAPER_SCENARIOS = ("load-step-1pct", "load-step-4pct", "load-step-tight-omega", "load-step-tighter-omega",
                   "gen-trip-mpc", "gen-trip-pid", "load-step-1pct-pid")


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


@pytest.mark.parametrize("name", [n for n in PAPER_SCENARIOS if "pid" not in n])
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
    """Case 3, omega in [0.85, 1.10]: ω stays inside the limits."""
    p = runs["load-step-tight-omega"].metrics["paper"]
    assert p["omega_min"] >= 0.85 - 0.005 and p["omega_max"] <= 1.10 + 0.005


def test_case3_the_speed_limit_is_far_while_h_st_is_at_its_maximum(runs):
    """Why P_g* does not move in case 3 here (README, Results): the MPC closes g at its rate limit
    for the first 3 s, so ω peaks early (≈ 2.8 s) while h_st is still far below its limit; when
    h_st reaches its maximum (≈ 10-16 s) ω is back near ω*, far below 1.10. The paper's mechanism
    needs both at once; here they are apart in time, so P_g* stays at P_g0."""
    res = runs["load-step-tight-omega"]
    ts, lim = res.timeseries, soft_limits("load-step-tight-omega")
    at_max = ts["h_st"] >= lim["h_st_max"] - 0.005
    assert at_max.any(), "h_st must reach its maximum"
    assert np.max(ts["omega"][at_max]) < lim["omega_max"] - 0.1
    decrease = ts.t < 60.0
    peak = np.argmax(ts["omega"][decrease])
    assert ts.t[peak] < 4.0 and ts["h_st"][peak] < lim["h_st_max"] - 0.1
    assert np.max(np.abs(ts["p_g_ref_cmd"] - ts["p_g_ref"][0])) < 0.01
    assert res.metrics["mpc"]["slack_max"]["h_st"] < 0.005  # the h_st limit holds by g alone


def test_speed_limits_the_hydraulics_cannot_hold_move_the_power_reference(runs):
    """omega in [0.90, 1.05]: the vane alone cannot keep omega inside, so the MPC moves P_g*
    and holds the upper limit."""
    tight, wide = runs["load-step-tighter-omega"], runs["load-step-1pct"]
    p_g_ref = tight.timeseries["p_g_ref_cmd"]
    assert np.max(np.abs(p_g_ref - 0.8)) > 0.03  # the MPC moves P_g* away from 0.8
    assert np.max(p_g_ref[tight.timeseries.t < 60]) > 0.8  # up while overspeeding
    assert np.max(np.abs(wide.timeseries["p_g_ref_cmd"] - 0.8)) < 0.01  # and only where it must
    assert tight.metrics["paper"]["omega_max"] <= 1.05 + 0.005
    assert wide.metrics["paper"]["omega_max"] > 1.05 + 0.02  # without the limit omega goes higher


def test_tighter_omega_misses_its_lower_limit_where_p_g_ref_has_no_authority(runs):
    """After the load increase (t = 60 s) ω falls below 0.90: the MPC plans ω slack, lowers P_g*
    while the VSG is unsaturated, and returns P_g* to P_g0 while the VSG is saturated at P_g = 1
    (the model holds P_g at its limit: P_g* moves nothing there). Slack use is in metrics.json."""
    res = runs["load-step-tighter-omega"]
    ts, lim = res.timeseries, soft_limits("load-step-tighter-omega")
    low = ts["omega"] < lim["omega_min"]
    assert low.any() and np.all(ts.t[low] > 60.0)
    assert res.metrics["mpc"]["slack_steps"]["omega"] > 0
    assert res.metrics["mpc"]["slack_t_max_s"]["omega"] > 60.0
    assert np.any(ts["mpc_slack_omega"][low] > 0.01)  # the plan uses the ω slack while ω is low
    sat = (ts["vsg_saturated"] > 0.5) & low
    unsat = ~(ts["vsg_saturated"] > 0.5) & low
    assert sat.any() and unsat.any()
    p_g0 = ts["p_g_ref"][0]
    assert np.min(ts["p_g_ref_cmd"][unsat]) < p_g0 - 0.03  # lowered while it has authority
    held = sat & (ts.t > ts.t[sat][0] + 0.5)  # one MPC step after saturation is seen
    assert np.max(np.abs(ts["p_g_ref_cmd"][held] - p_g0)) < 0.005  # back at P_g0 while saturated


def test_the_baseline_pid_keeps_h_st_within_its_limits_in_both_cases(runs):
    """The fair baseline (config/pid_governor.yaml, picked by `vshp study governor-tradeoff`)."""
    lo, hi = soft_limits("load-step-1pct")["h_st_min"], soft_limits("load-step-1pct")["h_st_max"]
    assert runs["load-step-1pct-pid"].metrics["paper"]["h_st_max"] <= hi
    assert runs["gen-trip-pid"].metrics["paper"]["h_st_min"] >= lo
    assert runs["gen-trip-pid"].metrics["paper"]["h_st_max"] <= hi


def test_after_the_unit_loss_the_mpc_does_not_beat_the_fair_baseline(runs):
    """The paper's claim, measured (README, Results): both open g at the servo's 0.2 pu/s from
    their first step after the trip, the MPC one 200 ms step later than the 20 ms PID, so the MPC
    is slightly behind on every figure: ω min, the half-way time of g, P_m over the first 5 s.
    Its knowledge of h_st buys nothing here: the h_st minimum (≈ 0.82) is far from 0.5."""
    mpc, pid = runs["gen-trip-mpc"].timeseries, runs["gen-trip-pid"].timeseries
    c = compare(mpc, pid, runs["load-step-1pct"].metrics, runs["load-step-1pct-pid"].metrics)
    mpc_steps = np.diff(mpc["g_ref_cmd"][::20][:8])
    assert mpc_steps[0] == pytest.approx(0.04, abs=1e-9) and np.allclose(mpc_steps, 0.04, atol=1e-9)
    pid_rate = (pid.at("g_ref_cmd", 2.0) - pid.at("g_ref_cmd", 0.1)) / 1.9
    assert pid_rate == pytest.approx(0.2, abs=1e-9)  # the PID at the same rate limit, every 20 ms
    assert runs["gen-trip-mpc"].metrics["paper"]["h_st_min"] > 0.5 + 0.2
    m = c["margin"]
    assert m["omega_min"] < 0 and m["g_half_rise_s"] < 0 and m["p_m_mean_first"] < 0
    assert abs(m["omega_min"]) < 0.005 and abs(m["g_half_rise_s"]) <= 0.2 + 1e-9
    for ts in (mpc, pid):
        assert np.min(ts["omega"]) > 0.8  # far from a stall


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
