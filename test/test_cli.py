"""`vshp` as a user runs it: outputs, progress, and clear errors for bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

REQUIRED_COLUMNS = ["t", "delta_f", "p_g", "p_g_ref", "g_ref", "g", "q", "q_hr", "h_st", "h", "omega",
                    "omega_ref", "p_m", "p_load"]


def vshp(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vshp_ros.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_scenarios_lists_the_design_scenarios():
    res = vshp("scenarios")
    assert res.returncode == 0, res.stderr
    for name in ("steady", "load-step-1pct", "load-step-4pct", "load-step-tight-omega", "gen-trip-mpc",
                 "gen-trip-pid"):
        assert name in res.stdout


def test_run_writes_timeseries_metrics_and_plots(tmp_path):
    out = tmp_path / "run"
    res = vshp("run", "open-loop-load-step", "--out", str(out), "--duration", "3")
    assert res.returncode == 0, res.stderr
    assert "100%" in res.stderr  # progress shown
    with open(out / "timeseries.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[: len(REQUIRED_COLUMNS)] == REQUIRED_COLUMNS
    assert len(rows) == 301  # one row per 10 ms tick, 0 .. 3 s
    assert float(rows[-1]["t"]) == pytest.approx(3.0)
    assert float(rows[-1]["delta_f"]) > 0  # load shed at t = 0 raises the frequency
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["extremes"]["delta_f"]["max"] == pytest.approx(max(float(r["delta_f"]) for r in rows))
    assert metrics["extremes"]["h_st"]["final"] == pytest.approx(float(rows[-1]["h_st"]))
    assert metrics["events"][0]["kind"] == "load_step"
    png = (out / "plots" / "panels.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "run.partial").exists()


def test_set_overrides_a_parameter(tmp_path):
    out = tmp_path / "run"
    res = vshp("run", "open-loop-load-step", "--out", str(out), "--duration", "2", "--set",
               "plant.servo.t_g_s=0.5", "--no-plots", "-q")
    assert res.returncode == 0, res.stderr
    assert not (out / "plots" / "panels.png").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "no-such-scenario"], "unknown scenario 'no-such-scenario'"),
        (["run", "open-loop-load-step", "--set", "plant.servo.t_g_s=-1"], "plant.servo.t_g_s"),
        (["run", "open-loop-load-step", "--set", "plant.servo.tgs=1"], "unknown parameter"),
        (["run", "open-loop-load-step", "--set", "novalue"], "KEY=VALUE"),
        (["run", "open-loop-load-step", "--duration", "-5"], "--duration must be positive"),
    ],
)
def test_bad_input_exits_nonzero_with_a_message_and_no_output(tmp_path, args, message):
    out = tmp_path / "run"
    res = vshp(*args, "--out", str(out))
    assert res.returncode == 2
    assert message in res.stderr
    assert "Traceback" not in res.stderr
    assert not out.exists() and not (tmp_path / "run.partial").exists()


def test_existing_output_is_not_clobbered(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    res = vshp("run", "open-loop-load-step", "--out", str(out), "--duration", "1", "-q")
    assert res.returncode == 2 and "--overwrite" in res.stderr
    assert (out / "metrics.json").read_text() == "{}"
    res = vshp("run", "open-loop-load-step", "--out", str(out), "--duration", "1", "-q", "--overwrite")
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "metrics.json").read_text())["ticks"] == 101


def test_params_lists_every_node_with_units():
    res = vshp("params")
    assert res.returncode == 0, res.stderr
    for key in ("plant.waterway.c_s_s", "vsg.droop", "plant_simulator.substeps", "mpc_controller.slack.omega_min",
                "kalman_filter.period_s", "pid_governor.k_p", "vsg_controller.period_s", "pll_estimator.period_s"):
        assert key in res.stdout
    res = vshp("params", "nope")
    assert res.returncode == 2 and "no parameter section 'nope'" in res.stderr


def test_run_paper_draws_the_three_figures_and_the_table(tmp_path):
    out = tmp_path / "paper"
    res = vshp("run", "paper", "--out", str(out), "--duration", "2", "-q")
    assert res.returncode == 0, res.stderr
    for fig in ("fig6_kalman.png", "fig7_load_steps.png", "fig8_gen_trip.png", "fig9_case3.png"):
        assert (out / "figures" / fig).read_bytes()[:4] == b"\x89PNG"
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"load-step-1pct", "load-step-4pct", "load-step-tight-omega", "gen-trip-mpc",
                            "gen-trip-pid", "load-step-tighter-omega", "load-step-1pct-pid", "comparison"}
    assert set(summary["comparison"]["margin"]) >= {"omega_min", "g_half_rise_s", "p_m_mean_first"}
    assert "| after the unit loss | MPC | baseline PID |" in (out / "summary.md").read_text()
    assert summary["load-step-1pct"]["p_g_change_at_2s"] < -0.2
    assert "| load-step-4pct |" in (out / "summary.md").read_text()


def test_an_interrupt_stops_a_run_started_with_sigint_ignored(tmp_path):
    """A non-interactive shell's `vshp run ... &` starts with SIGINT ignored; `kill -INT` must
    still stop the run, keep what it recorded and exit 130."""
    import signal
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "vshp_ros.cli", "run", "load-step-1pct", "--duration", "3000",
                             "--out", str(out), "-q"], stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    partial = out.with_name("run.partial")
    deadline = time.monotonic() + 120
    while not (partial / "timeseries.csv").exists():  # the run is under way
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    # 130, or death by SIGINT (a shell shows both as $? = 130): an interrupt that lands inside
    # an extension module's import leaves CPython's "unhandled KeyboardInterrupt" flag set even
    # though vshp handled it, and the interpreter then exits through SIGINT
    assert proc.returncode in (130, -signal.SIGINT), err
    assert "kept in" in err and (partial / "failure.json").exists()
