"""`vshp results BAG --out DIR` (issue 15 item 3): timeseries.csv, metrics.json and the plots
of any bag of a run, streamed; the same numbers as the run itself wrote."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from test_results_stream import _recorded_run

from vshp_ros.results import Timeseries

REPO = Path(__file__).resolve().parents[1]
#: the part of metrics.json that comes from the messages (the rest is the transport's)
RESULT_KEYS = ("duration_s", "ticks", "extremes", "paper", "violations", "mpc", "kalman_rmse", "events")


def vshp(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vshp_ros.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONPATH": str(REPO)})


def test_results_of_a_dds_run_bag_equal_what_the_run_wrote(tmp_path):
    from test_dds_support import dds_environment

    run = tmp_path / "run"
    with dds_environment():
        proc = vshp("run", "load-step-1pct", "--backend", "dds", "--duration", "1.5", "--no-plots", "-q",
                    "--out", str(run))
    assert proc.returncode == 0, proc.stderr
    proc = vshp("results", str(run / "bag"), "--out", str(tmp_path / "res"))
    assert proc.returncode == 0, proc.stderr
    assert f"parameters from {run / 'params.yaml'}" in proc.stdout
    assert (tmp_path / "res" / "timeseries.csv").read_text() == (run / "timeseries.csv").read_text()
    got, want = (json.loads((d / "metrics.json").read_text()) for d in (tmp_path / "res", run))
    for key in RESULT_KEYS:
        assert got[key] == want[key], key
    assert got["scenario"] == "load-step-1pct" and got["bag"] == str(run / "bag")
    for png in ("panels.png", "kalman.png"):
        assert (tmp_path / "res" / "plots" / png).stat().st_size > 10_000
    # every node's /diagnostics is in the bag, summarised by `vshp results` and `vshp bag-info`
    diag = got["diagnostics"]
    for node in ("plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller", "pid_governor",
                 "vsg_controller"):
        assert {f"{node}: inputs", f"{node}: timing"} <= diag.keys()
        assert diag[f"{node}: timing"]["arrays"] >= 1
    assert {"plant_simulator: plant", "mpc_controller: mpc", "vsg_controller: vsg",
            "pid_governor: control"} <= diag.keys()
    assert diag["pid_governor: control"]["last_message"] == "in control: mpc"
    assert "/diagnostics:" in proc.stdout and "plant_simulator: plant" in proc.stdout
    recorder = want["transport"]["recorder"]
    assert recorder["recorded"]["/diagnostics"] == recorder["sent"]["/diagnostics"] > 0
    info = vshp("bag-info", str(run / "bag"))
    assert info.returncode == 0 and "Topic: /diagnostics" in info.stdout and "Diagnostics:       " in info.stdout


def test_a_bag_in_arrival_order_in_a_namespace_without_its_run_folder(tmp_path):
    live, _, _ = _recorded_run(tmp_path, 2.0, jitter_s=0.2, namespace="/plant7")
    proc = vshp("results", str(tmp_path / "bag"), "--out", str(tmp_path / "res"), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "no scenario named by the bag or its folder" in proc.stdout
    assert (tmp_path / "res" / "timeseries.csv").read_text() == (tmp_path / "live.csv").read_text()
    got = json.loads((tmp_path / "res" / "metrics.json").read_text())
    assert got["namespace"] == "/plant7" and got["ticks"] == live["ticks"] == 201
    assert got["paper"] == json.loads(json.dumps(live["paper"]))
    assert not (tmp_path / "res" / "plots").exists()
    # results already there: refused, then replaced with --overwrite
    again = vshp("results", str(tmp_path / "bag"), "--out", str(tmp_path / "res"), "--no-plots")
    assert again.returncode == 2 and "already holds timeseries.csv, metrics.json" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1
    assert vshp("results", str(tmp_path / "bag"), "--out", str(tmp_path / "res"), "--no-plots",
                "--overwrite").returncode == 0


def test_what_is_no_bag_of_a_run_is_one_line_and_exit_2(tmp_path):
    proc = vshp("results", str(tmp_path / "nothing"), "--out", str(tmp_path / "res"))
    assert proc.returncode == 2 and "no such bag folder" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    from vshp_ros import bag
    from vshp_ros import messages as m

    with bag.BagWriter(tmp_path / "b", [("/vshp/setpoints", m.SETPOINTS, "data")]) as w:
        w.write_message("/vshp/setpoints", m.make(m.SETPOINTS, 0.0))
    proc = vshp("results", str(tmp_path / "b"), "--out", str(tmp_path / "res"))
    assert proc.returncode == 2 and "no messages on /vshp/plant/state" in proc.stderr, proc.stderr
    assert not (tmp_path / "res").exists()


def test_a_long_table_is_read_for_plotting_in_bounded_rows(tmp_path):
    path = tmp_path / "ts.csv"
    n = 10_001
    with path.open("w") as f:
        f.write("t,x,s\n")
        for k in range(n):
            f.write(f"{k * 0.01!r},{k % 7},{'ab'[k % 2]}\n")
    full = Timeseries.read_csv(path)
    assert len(full.t) == n and full["s"][:3] == ["a", "b", "a"]
    few = Timeseries.read_csv(path, max_rows=1000)
    assert len(few.t) <= 1001 and few.t[-1] == full.t[-1] and few.t[0] == 0.0
    assert np.all(np.diff(few.t) > 0) and set(np.round(np.diff(few.t[:-1]), 9)) == {0.11}
