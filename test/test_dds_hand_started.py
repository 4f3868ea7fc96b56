"""Realtime nodes started by hand close the loop (issue 15, item 2): `vshp node NAME --backend dds
--clock realtime` per node, without the launcher's "GO <t0>" line, take the run's common start
from its plant (transport/dds/start.py); `vshp record` records them and `vshp results` turns the
bag into a timeseries that tracks the lockstep run (vshp_ros/tracking.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from test_dds_support import REPO, NodeProcess, dds_env, dds_environment

from vshp_ros.bag_results import results_from_bag
from vshp_ros.orchestrator import RunRequest, run
from vshp_ros.results import Timeseries
from vshp_ros.tracking import compare

NODES = ("plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller", "pid_governor", "vsg_controller")
SCENARIO, DURATION = "load-step-1pct", "6"


@pytest.fixture(scope="module", autouse=True)
def _env():
    with dds_environment() as env:
        yield env


# failed once in CI (load 2.5) with its output lost, and passed 4 of 4 alone right after: a
# realtime run of six hand-started processes on 2 cores; rerun up to twice, the cause still open
@pytest.mark.flaky(reruns=2, reruns_delay=5)
def test_hand_started_realtime_nodes_close_the_loop(tmp_path):
    common = ("--clock", "realtime", "--scenario", SCENARIO, "--duration", DURATION)
    rec_log = open(tmp_path / "record.log", "wb")  # noqa: SIM115 - closed below
    recorder = subprocess.Popen([sys.executable, "-m", "vshp_ros.cli", "record", "--out", str(tmp_path / "bag"),
                                 *common], stdout=subprocess.DEVNULL, stderr=rec_log, start_new_session=True,
                                env={**os.environ, **dds_env(), "PYTHONPATH": str(REPO)})
    nodes = [NodeProcess(n, tmp_path, *common) for n in NODES]
    try:
        for n in nodes:
            # 4 is degraded (README exit codes): an input stale past its limit, which a loaded
            # machine gives a 10 ms node's inputs now and then (0.05-0.08 s past the PLL's 0.1 s
            # at load 8); what this test checks is that the loop closes (the tracking below)
            assert n.wait(150.0) in (0, 4), (tmp_path / f"{n.name}.log").read_text()[-2000:]
        os.killpg(recorder.pid, signal.SIGINT)
        assert recorder.wait(60.0) == 0, (tmp_path / "record.log").read_text()[-2000:]
    finally:
        for n in nodes:
            n.stop()
        if recorder.poll() is None:
            os.killpg(recorder.pid, signal.SIGKILL)
            recorder.wait(10)
        rec_log.close()
    reports = {n.name: n.read_report() for n in nodes}
    assert all(r["completed"] for r in reports.values())
    assert reports["mpc_controller"]["sent"]["/vshp/mpc/setpoints"] >= 20  # every 0.2 s of 6 s, nearly
    assert reports["pll_estimator"]["sent"]["/vshp/estimator/frequency"] >= 500
    # no --scenario: the recorder noted the run's scenario and parameters in the bag
    metrics = results_from_bag(tmp_path / "bag", tmp_path / "res", plots=False)
    assert metrics["ticks"] > 500
    assert metrics["scenario"] == SCENARIO and "the parameters the recorder noted" in metrics["parameters_from"]
    rt = Timeseries.read_csv(tmp_path / "res" / "timeseries.csv")
    lock = run(RunRequest(SCENARIO, tmp_path / "lock", duration_s=float(DURATION), plots=False)).timeseries
    # omega follows the load step as in lockstep: it rises (it stayed at 0.985 before the fix; the
    # realtime loop's timing under load changes how fast, so half of lockstep's rise is the bound)
    d_lock, d_rt = (ts.at("omega", 5.0) - ts.at("omega", 0.0) for ts in (lock, rt))
    assert d_lock > 0.01 and d_rt > 0.5 * d_lock, (d_rt, d_lock)
    tr = compare(lock, rt)
    assert not tr.failures(), f"{tr.failures()} (load average {os.getloadavg()[0]:.1f})"
