"""A run split over two hosts (issue 15): two network namespaces joined by a link stand for two
machines (netns_support.TwoHosts); the owner host runs the plant and the recorder with
`vshp run ... --nodes plant_simulator,recorder`, the other host the four controllers with
`vshp join`, each host's Cyclone config from `--interface/--peer`, so every tick crosses the
link twice. A sync run equals lockstep also over an impaired link (delay, jitter, loss), a
realtime run tracks lockstep on a clean one, a node lost on the joining host fails the owner's
run loudly, and bad network flags exit 2 before anything starts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from netns_support import TwoHosts, available
from test_dds_support import REPO, session_domain_id

from vshp_ros.orchestrator import RunRequest, run
from vshp_ros.results import Timeseries
from vshp_ros.tracking import compare

REASON = available()
needs_netns = pytest.mark.skipif(REASON is not None, reason=f"two hosts need network namespaces: {REASON}")
SCENARIO = "load-step-1pct"
OWNER_NODES = "plant_simulator,recorder"
#: wall-clock measurements, not simulation results
TIMING_COLUMNS = {"mpc_solve_ms"}
BAD_XML = ('<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface name="nosuchif0"/></Interfaces>'
           "</General></Domain></CycloneDDS>")


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"}
    return {**env, "ROS_DOMAIN_ID": str(session_domain_id()), "PYTHONPATH": str(REPO),
            "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def _net(hosts: TwoHosts, host: str) -> list[str]:
    return ["--interface", hosts.dev[host], "--peer", hosts.addr[hosts.other(host)]]


def split_run(hosts: TwoHosts, tmp: Path, clock: str, duration: float, *, kill: str | None = None,
              timeout_s: float = 400.0) -> tuple[subprocess.CompletedProcess, subprocess.CompletedProcess]:
    """The owner on host A, `vshp join` on host B; `kill`: a node of B to SIGKILL once running."""
    vshp = [sys.executable, "-m", "vshp_ros.cli"]
    owner = hosts.popen("A", [*vshp, "run", SCENARIO, "--backend", "dds", "--clock", clock, "--duration",
                              str(duration), "--nodes", OWNER_NODES, "--out", str(tmp / "run"), "-q", "--no-plots",
                              *_net(hosts, "A")], env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                        text=True)
    join = hosts.popen("B", [*vshp, "join", "--out", str(tmp / "join"), *_net(hosts, "B")], env=_env(),
                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        if kill is not None:
            running = tmp / "run.partial" / "logs" / "running"
            deadline = time.monotonic() + 200
            while not running.exists():
                assert time.monotonic() < deadline and owner.poll() is None, "the split run did not start"
                time.sleep(0.1)
            time.sleep(2.0)
            pids = subprocess.run(["pgrep", "-f", f"node {kill} --backend dds --spec {tmp / 'join'}"],
                                  capture_output=True, text=True).stdout.split()
            assert pids, f"{kill} is not running on host B"
            os.kill(int(pids[0]), 9)
        j_out, j_err = join.communicate(timeout=timeout_s)
        o_out, o_err = owner.communicate(timeout=timeout_s)
    finally:
        for p in (owner, join):
            if p.poll() is None:
                p.kill()
                p.communicate()
    return (subprocess.CompletedProcess(owner.args, owner.returncode, o_out, o_err),
            subprocess.CompletedProcess(join.args, join.returncode, j_out, j_err))


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    out = tmp_path_factory.mktemp("lock")
    return {d: run(RunRequest(SCENARIO, out / f"lock{d}", duration_s=d, plots=False)) for d in (5.0, 6.0)}


@needs_netns
def test_a_split_sync_run_over_an_impaired_link_equals_lockstep(tmp_path, lockstep):
    with TwoHosts("relay", delay_ms=5.0, jitter_ms=2.0, loss=0.01, seed=3) as hosts:
        owner, join = split_run(hosts, tmp_path, "sync", 5.0)
    assert owner.returncode == 0 and join.returncode == 0, owner.stderr[-3000:] + join.stderr[-3000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert set(metrics["nodes"]) == {"plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller",
                                     "pid_governor", "vsg_controller"}  # the joined host's nodes reported too
    assert metrics["transport"]["recorder"]["lost"] == {}
    a = Timeseries.read_csv(tmp_path / "run" / "timeseries.csv").cols
    b = lockstep[5.0].timeseries.cols
    assert list(a) == list(b) and len(a["t"]) == len(b["t"]) == 501
    for name in a:
        if name in TIMING_COLUMNS:
            continue
        if isinstance(b[name], list):
            assert list(a[name]) == list(b[name]), name
        else:
            x, y = np.asarray(a[name], float), np.asarray(b[name], float)
            assert np.array_equal(np.isnan(x), np.isnan(y)), name
            assert np.nanmax(np.abs(x - y)) <= 1e-9, name


@needs_netns
def test_a_split_realtime_run_tracks_lockstep(tmp_path, lockstep):
    with TwoHosts("veth") as hosts:
        owner, join = split_run(hosts, tmp_path, "realtime", 6.0)
    assert owner.returncode == 0 and join.returncode == 0, owner.stderr[-3000:] + join.stderr[-3000:]
    rt = Timeseries.read_csv(tmp_path / "run" / "timeseries.csv")
    tr = compare(lockstep[6.0].timeseries, rt)
    assert tr.common_ticks > 0.9 * len(lockstep[6.0].timeseries.t)
    assert not tr.failures(), f"{tr.failures()} (load average {os.getloadavg()[0]:.1f})"
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["nodes"]["mpc_controller"]["sent"]["/vshp/mpc/setpoints"] >= 20


@needs_netns
def test_a_node_lost_on_the_joined_host_fails_the_owners_run_loudly(tmp_path):
    with TwoHosts("veth") as hosts:
        owner, join = split_run(hosts, tmp_path, "realtime", 30.0, kill="vsg_controller")
    assert owner.returncode == 1 and join.returncode == 1, owner.stderr[-3000:]
    assert "vshp: run failed:" in owner.stderr and "vsg_controller died" in owner.stderr, owner.stderr[-3000:]
    failure = json.loads((tmp_path / "run.partial" / "failure.json").read_text())
    assert failure["status"] == "failed" and failure["bag_closed"]


@pytest.mark.parametrize("flags, named", [
    (["--interface", "nosuchif0"], "--interface nosuchif0: no such network interface"),
    (["--peer", "no-such-host.invalid"], "--peer no-such-host.invalid: cannot be resolved"),
    ([], "CYCLONEDDS_URI="),  # a Cyclone XML with an interface this host lacks: Cyclone refuses it
])
def test_bad_network_flags_exit_2_naming_them_before_anything_starts(tmp_path, flags, named):
    for cmd in (["run", SCENARIO, "--backend", "dds", "--nodes", OWNER_NODES, "--out", str(tmp_path / "r")],
                ["join", "--out", str(tmp_path / "j")], ["record", "--out", str(tmp_path / "bag")]):
        env = _env() if flags else {**_env(), "CYCLONEDDS_URI": BAD_XML}
        res = subprocess.run([sys.executable, "-m", "vshp_ros.cli", *cmd, *flags], env=env, capture_output=True,
                             text=True, timeout=60)
        assert res.returncode == 2 and named in res.stderr, (cmd, res.stderr)
        assert not (tmp_path / "r.partial").exists() and not (tmp_path / "bag").exists()
