"""Processes of the dds transport come and go cleanly: a node that dies fails the run with its
name (keeping what was recorded), SIGINT/SIGTERM to `vshp run` stops every child, stale inputs
make the plant hold its commands (counted), and `vshp node` rejects bad input with a clear
message."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from test_dds_support import REPO, NodeProcess, alive, dds_env, dds_environment, in_child, wait_for, wait_until

from vshp_ros.nodes import base as topics
from vshp_ros.orchestrator import RunError, RunRequest, run

PROBE = "vshp_ros.transport.dds.probe"


@pytest.fixture(scope="module", autouse=True)
def _env():
    with dds_environment() as env:
        yield env




def test_a_node_that_dies_fails_the_run_naming_it(tmp_path):
    out = tmp_path / "run"
    result: dict = {}

    def orchestrate() -> None:
        try:
            run(RunRequest("open-loop-load-step", out, backend="dds", clock="realtime", duration_s=60.0, plots=False))
        except BaseException as err:
            result["error"] = err

    thread = threading.Thread(target=orchestrate)
    thread.start()
    try:
        logs = out.with_name("run.partial") / "logs"
        pids = wait_for(logs / "pids.json")
        wait_until(lambda: (logs / "running").exists(), what="run started")
        os.kill(pids["plant_simulator"], signal.SIGKILL)
    finally:
        thread.join(120.0)
    assert not thread.is_alive()
    err = result.get("error")
    assert isinstance(err, RunError), err
    assert "plant_simulator" in str(err) and "died" in str(err)
    wait_until(lambda: not any(alive(p) for p in pids.values()), 30.0, "all children gone")
    assert not out.exists()  # a failed run is never taken for a whole one ...
    partial = out.with_name("run.partial")  # ... but what it recorded is kept, and named
    assert f"kept in {partial}/" in str(err)
    assert json.loads((partial / "failure.json").read_text())["status"] == "failed"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_the_orchestrator_stops_every_child(tmp_path, sig):
    out = tmp_path / "run"
    env = {**os.environ, **dds_env(), "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "vshp_ros.cli", "run", "open-loop-load-step", "--backend", "dds",
                             "--clock", "realtime", "--duration", "120", "--out", str(out), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        logs = out.with_name("run.partial") / "logs"
        pids = wait_for(logs / "pids.json")
        wait_until(lambda: (logs / "running").exists(), what="run started")
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130
    wait_until(lambda: not any(alive(p) for p in pids.values()), 30.0, "all children gone")
    assert not out.exists()
    assert b"Traceback" not in stderr and b"interrupted" in stderr, stderr.decode()
    assert (out.with_name("run.partial") / "bag" / "metadata.yaml").exists()  # the bag was closed, and kept


def test_stale_setpoints_make_the_plant_hold_and_are_counted(tmp_path):
    plant = NodeProcess("plant_simulator", tmp_path, "--scenario", "steady-open-loop", "--clock", "realtime",
                        "--duration", "8", "--discovery-timeout", "0")
    try:
        plant.wait_ready()
        # 10 setpoints stamped with the plant's own time, then silence: stale after 50 ticks
        in_child(f"{PROBE}.publish", topics.SETPOINTS, {"g_ref": 0.7, "p_g_ref": 0.8, "source": "test"}, 10,
                 0.01, topics.MEASUREMENT, 0.0, 10.0, 1, "")  # run id "": a lone node's
        assert plant.wait(60.0) == 4  # stale past its limit: degraded (health.py), as `vshp run` says
        rep = plant.read_report()
        assert rep["degraded"]["stale_inputs"][0]["topic"] == topics.SETPOINTS
    finally:
        plant.stop()
    assert rep["completed"]
    assert rep["taken"][topics.SETPOINTS] == 10
    assert rep["stale_steps"][topics.SETPOINTS] > 0
    assert rep["diagnostics"]["inputs"][topics.SETPOINTS]["stale_steps"] == rep["stale_steps"][topics.SETPOINTS]
    assert rep["realtime"]["missed_deadlines"] >= 0 and rep["step_time_ms"]["n"] == rep["steps"]


def vshp_node(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    full = {**os.environ, **dds_env(), "PYTHONPATH": str(REPO), **(env or {})}
    return subprocess.run([sys.executable, "-m", "vshp_ros.cli", "node", *args], capture_output=True, text=True,
                          env=full, timeout=60)


@pytest.mark.parametrize("args, env, words", [
    (["no_such_node", "--backend", "dds"], None, "unknown node 'no_such_node'"),
    (["plant_simulator", "--backend", "dds", "--params-file", "/nonexistent.yaml"], None, "/nonexistent.yaml"),
    (["plant_simulator", "--backend", "dds", "--scenario", "no-such-scenario"], None, "unknown scenario"),
    (["plant_simulator", "--backend", "dds"], {"ROS_DOMAIN_ID": "abc"}, "ROS_DOMAIN_ID"),
    (["plant_simulator", "--backend", "dds", "--duration", "-1"], None, "--duration"),
    (["plant_simulator", "--backend", "zmq"], None, "unknown backend"),
    (["plant_simulator", "--backend", "dds", "--namespace", "9plants"], None, "--namespace '9plants'"),
    (["plant_simulator", "--backend", "dds", "--run-id", "a;b"], None, "run id 'a;b'"),
])
def test_vshp_node_rejects_bad_input(args, env, words):
    res = vshp_node(*args, env=env)
    assert res.returncode == 2, res.stderr
    assert words in res.stderr and "Traceback" not in res.stderr


def test_vshp_node_runs_by_hand_with_a_params_file(tmp_path):
    from vshp_ros.config import resolve

    _, cfg = resolve("open-loop-load-step", {"plant_simulator.substeps": 3})
    cfg.dump(tmp_path / "params.yaml")
    res = vshp_node("plant_simulator", "--backend", "dds", "--params-file", str(tmp_path / "params.yaml"),
                    "--scenario", "open-loop-load-step", "--duration", "0.5", "--discovery-timeout", "0",
                    "--report", str(tmp_path / "r.json"))
    assert res.returncode == 0, res.stderr
    assert "VSHP_DONE" in res.stdout
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["completed"] and rep["steps"] == 51 and rep["sent"]["/vshp/plant/state"] == 51


def watch_leave(topic: str, timeout_s: float) -> dict:
    """In the probe process: wait until a publication on `topic` is discovered, then until it
    is gone; the wall-clock time it went (None if it did not within timeout_s)."""
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState

    from vshp_ros.transport.dds.participant import RosParticipant

    p = RosParticipant(None)
    try:
        reader = BuiltinDataReader(p.dp, BuiltinTopicDcpsPublication)
        alive_cond = ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Alive)

        def present() -> bool:
            return any(s.topic_name == topic for s in reader.read(N=1000, condition=alive_cond))

        deadline = time.monotonic() + timeout_s
        while not present():
            if time.monotonic() > deadline:
                return {"seen": False, "gone_at": None}
            time.sleep(0.02)
        seen_at = time.time()
        while present():
            if time.monotonic() > deadline:
                return {"seen": True, "seen_at": seen_at, "gone_at": None}
            time.sleep(0.02)
        return {"seen": True, "seen_at": seen_at, "gone_at": time.time()}
    finally:
        p.close()


def test_a_stopped_node_leaves_the_graph_at_once(tmp_path):
    """SIGTERM: the node deletes its participant, so peers drop it now, not after the ~10 s lease."""
    from test_dds_support import Background

    watcher = Background(f"{__name__}.watch_leave", "rt/vshp/plant/state", 60.0)
    plant = NodeProcess("plant_simulator", tmp_path, "--scenario", "steady-open-loop", "--clock", "realtime",
                        "--duration", "60", "--discovery-timeout", "0")
    try:
        plant.wait_ready()
        time.sleep(3.0)  # let the watcher (a fresh process) discover the plant first
        sent_at = time.time()
        os.killpg(plant.proc.pid, signal.SIGTERM)
        assert plant.wait(30.0) == 0
        res = watcher.result(timeout_s=90.0)
    finally:
        plant.stop()
        watcher.stop()
    assert res["seen"], "the watcher never saw the plant"
    assert res["gone_at"] is not None and res["gone_at"] - sent_at < 5.0, res
    assert plant.read_report()["completed"] is False  # stopped on request, reported
