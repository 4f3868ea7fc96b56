"""The backend contract (transport/backend.py): one lookup, one metrics schema; and the results
stream that every backend feeds (timeseries.csv and metrics.json in bounded memory)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections import defaultdict

import numpy as np
import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.errors import InputError
from vshp_ros.nodes import base as topics
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.orchestrator import RunRequest, hard_limits, run
from vshp_ros.results import STATE_COLUMNS, Recorder, ResultStream, Timeseries, compute_metrics, dump_json
from vshp_ros.transport.backend import BACKENDS, NODE_KEYS, TRANSPORT_KEYS, get_backend
from vshp_ros.transport.inproc import LockstepRuntime


def test_every_backend_is_looked_up_by_name():
    assert set(BACKENDS) == {"inproc", "dds", "rclpy"}
    for name in BACKENDS:
        backend = get_backend(name)
        assert backend.name == name and "sync" in backend.clocks
    with pytest.raises(InputError, match="--backend nope"):
        get_backend("nope")


def test_choosing_inproc_loads_no_dds_or_ros_library():
    code = ("import sys; from vshp_ros.transport.backend import get_backend; get_backend('inproc'); "
            "get_backend('dds'); print(sorted(m for m in sys.modules if m.split('.')[0] in ('cyclonedds', 'rclpy')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_the_inproc_metrics_have_the_schema_of_every_backend(tmp_path):
    res = run(RunRequest("load-step-1pct", tmp_path / "r", duration_s=1.0, plots=False))
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics == json.loads(dump_json(res.metrics))  # what was returned was written
    t = metrics["transport"]
    assert set(TRANSPORT_KEYS) <= set(t)
    assert t["backend"] == "inproc" and t["clock"] == metrics["clock"] == "lockstep" and t["ticks"] == 100
    names = {"plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller", "pid_governor", "vsg_controller"}
    assert set(metrics["nodes"]) == names
    for name, node in metrics["nodes"].items():
        assert set(NODE_KEYS) <= set(node), name
        assert node["step_time_ms"]["n"] == node["steps"] > 0, name
        assert "inputs" in node  # the node's own diagnostics, as before
    for key in ("missed_deadlines", "sync_timeouts", "rejected", "stale_steps", "step_time_ms"):
        assert set(t[key]) == names, key


def test_a_dds_run_has_the_same_schema(tmp_path):
    from test_dds_support import dds_environment

    with dds_environment():
        res = run(RunRequest("open-loop-load-step", tmp_path / "d", backend="dds", duration_s=0.5, plots=False))
    ref = run(RunRequest("open-loop-load-step", tmp_path / "i", duration_s=0.5, plots=False))
    assert set(TRANSPORT_KEYS) <= set(res.metrics["transport"])
    assert res.metrics["transport"]["backend"] == "dds"
    for node in res.metrics["nodes"].values():
        assert set(NODE_KEYS) <= set(node)
    # the results part of the schema is the same too
    shared = set(ref.metrics) & set(res.metrics)
    assert {"duration_s", "ticks", "extremes", "paper", "violations", "events", "nodes", "transport",
            "clock"} <= shared
    assert res.metrics["paper"] == pytest.approx(ref.metrics["paper"], abs=1e-9)


def _tee_run(scenario_name: str, seconds: float, csv_path):
    """A lockstep run feeding a ResultStream and a Recorder of every message."""
    scenario, cfg = resolve(scenario_name)
    nodes = create_nodes(cfg, scenario)
    stream = ResultStream(hard_limits(cfg, nodes), {p.topic for n in nodes for p in n.outputs}, csv_path)
    rec = Recorder()

    def both(topic, msg):
        stream(topic, msg)
        rec(topic, msg)

    LockstepRuntime(nodes, 0.01, both).run(int(round(seconds / 0.01)))
    return stream, rec, hard_limits(cfg, nodes)


def test_the_streamed_table_equals_the_table_aligned_afterwards(tmp_path, monkeypatch):
    import vshp_ros.results as results

    monkeypatch.setattr(results, "CHUNK_ROWS", 37)  # many chunks, one cut mid-way
    stream, rec, limits = _tee_run("load-step-1pct", 3.0, tmp_path / "ts.csv")
    metrics = stream.metrics()
    ref = Timeseries.from_recorder(rec)  # newest message at or before each tick, by searchsorted
    got = Timeseries.read_csv(tmp_path / "ts.csv")
    assert list(got.cols) == list(ref.cols)
    for name, col in ref.cols.items():
        if isinstance(col, list):
            assert got[name] == col, name
        else:
            assert np.array_equal(np.asarray(got[name]), np.asarray(col, dtype=float), equal_nan=True), name
    assert metrics["ticks"] == len(ref.t) == 301
    for name in STATE_COLUMNS:
        e = metrics["extremes"][name]
        assert e["min"] == np.min(ref[name]) and e["max"] == np.max(ref[name]) and e["final"] == ref[name][-1]
        assert e["t_min"] == ref.t[np.argmin(ref[name])] and e["t_max"] == ref.t[np.argmax(ref[name])]
    assert metrics["paper"]["p_g_change_at_2s"] == ref.at("p_g", 2.0) - ref["p_g"][0]
    assert metrics["paper"]["peak_abs_delta_f_pct"] == np.max(np.abs(ref["delta_f"])) * 100
    # a recorded run (a bag read back) goes through the same stream: same numbers
    again = compute_metrics(rec, limits, tmp_path / "again.csv")
    assert json.dumps(again, default=float) == json.dumps(metrics, default=float)
    assert (tmp_path / "again.csv").read_text() == (tmp_path / "ts.csv").read_text()


def test_the_kalman_error_pairs_each_estimate_with_the_state_at_its_stamp(tmp_path):
    stream, rec, _ = _tee_run("load-step-1pct", 2.0, None)
    truth = {s: f for s, f in rec.topics[topics.STATE]}
    pairs = [(f, truth[s]) for s, f in rec.topics[topics.KALMAN] if s in truth]
    assert len(pairs) == 101
    want = {k: float(np.sqrt(np.mean([(e[k] - x[k]) ** 2 for e, x in pairs]))) for k in ("g", "q", "q_hr", "h_st")}
    assert stream.metrics()["kalman_rmse"] == pytest.approx(want, rel=1e-12)


def _diag(t: float, status: str):
    return m.make(m.MPC_DIAGNOSTICS, t, status=status, solve_time_ms=1.0, step_time_ms=1.5, iterations=3)


def test_mpc_failures_mean_what_the_controller_counts_and_not_solved_counts_every_other_step():
    limits = {"p_g_min": 0.0, "p_g_max": 1.0, "g_ref_min": -1.0, "g_ref_max": 2.0, "g_ref_rate_max_per_s": 1.0,
              "setpoint_period_s": 0.2}
    stream = ResultStream(limits, [topics.STATE, topics.MPC_DIAGNOSTICS])
    statuses = ["solved", "late", "fallback_failed", "fallback_stale", "solved", "fallback_max_iter"]
    for k, status in enumerate(statuses):
        t = 0.2 * k
        stream(topics.STATE, m.make(m.PLANT_STATE, t, p_g=0.8, g=0.7, omega=1.0))
        stream(topics.MPC_DIAGNOSTICS, _diag(t, status))
    mpc = stream.metrics()["mpc"]
    assert mpc["steps"] == 6
    assert mpc["failures"] == 2  # the solver returned no solution (controller.counts["failures"])
    assert mpc["not_solved"] == 4  # late, stale and failed: no fresh in-time solution
    assert mpc["statuses"]["late"] == 1


def test_the_stream_keeps_no_rows(tmp_path):
    """Rows go to disk in chunks; nothing grows per tick (the violations keep one rate window)."""
    import vshp_ros.results as results

    stream, _, _ = _tee_run("open-loop-load-step", 30.0, tmp_path / "ts.csv")
    assert len(stream._rows) < results.CHUNK_ROWS
    assert len(stream.violations.tail_t) <= round(stream.violations.window / 0.01) + 1
    with open(tmp_path / "ts.csv") as f:
        assert sum(1 for _ in csv.reader(f)) == 1 + stream.ticks  # header + rows: nothing held back
    stream.close()
    with open(tmp_path / "ts.csv") as f:
        assert sum(1 for _ in csv.reader(f)) == 1 + 3001


def test_cli_and_paper_do_not_import_each_other():
    import ast
    from pathlib import Path

    import vshp_ros

    pkg = Path(vshp_ros.__file__).parent
    imported = defaultdict(set)
    for name in ("cli", "paper"):
        for node in ast.walk(ast.parse((pkg / f"{name}.py").read_text())):
            if isinstance(node, ast.ImportFrom):
                imported[name].add(node.module or "")
    assert "cli" not in imported["paper"] and "paper" in imported["cli"]


def test_exit_codes_are_defined_once():
    import re
    from pathlib import Path

    import vshp_ros

    pkg = Path(vshp_ros.__file__).parent
    where = [str(p.relative_to(pkg)) for p in pkg.rglob("*.py")
             if re.search(r"^EXIT_[A-Z_]+(, *EXIT_[A-Z_]+)* *=", p.read_text(), re.M)]
    assert where == ["exitcodes.py"]
