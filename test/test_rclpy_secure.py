"""Secured runs (SROS2, DDS Security in Enforce mode) on a ROS 2 Jazzy machine with sros2
(skipped elsewhere; the ROS job of .ci/run runs it). The policy itself is checked without ROS
in test_security_policy.py.

- a secured sync run equals lockstep; a secured realtime run tracks it;
- an unsecured process that publishes hostile setpoints and converter commands is heard by an
  unsecured run (the control experiment) and changes nothing in a secured one, where no node
  even receives it;
- a process in the PLL's enclave cannot create a /vshp/setpoints publisher;
- `ros2 bag record` in the recorder's enclave (the launch file's record:=true) records every topic,
  and `ros2 topic echo` in the operator's enclave reads the run but cannot publish setpoints;
- a keystore made for another domain is exit 2 with one line, before anything starts.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("vshp_msgs")
pytest.importorskip("sros2")

from vshp_ros.config import load_scenario, resolve
from vshp_ros.nodes.registry import node_names
from vshp_ros.orchestrator import RunRequest, run
from vshp_ros.tracking import compare
from vshp_ros.transport.rclpy_adapter import security
from vshp_ros.transport.spec import build_spec
from vshp_ros.transport.supervisor import child_env

HERE = Path(__file__).resolve().parent


def _schedule():
    return build_spec(SCENARIO, *resolve(SCENARIO, {})).schedule
SCENARIO = "load-step-1pct"
SKIP = {"mpc_solve_ms"}  # wall-clock timing


@pytest.fixture(scope="module")
def keystore():
    if security.domain_id() > security.MAX_SECURE_DOMAIN_ID:
        pytest.skip(f"ROS_DOMAIN_ID {security.domain_id()} cannot be secured (0-230 only)")
    with tempfile.TemporaryDirectory(prefix="vshp_keystore_") as tmp:
        path = Path(tmp) / "ks"
        security.prepare_keystore(path, _schedule(), Path(tmp) / "policy.xml")
        yield path


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _differences(a: Path, b: Path) -> list[str]:
    """Columns in which two timeseries.csv differ (beyond 1e-9), with the first time."""
    ra, rb = _rows(a), _rows(b)
    if len(ra) != len(rb):
        return [f"{len(ra)} rows against {len(rb)}"]
    out = []
    for col in ra[0]:
        if col in SKIP:
            continue
        for x, y in zip(ra, rb, strict=True):
            try:
                same = abs(float(x[col]) - float(y[col])) <= 1e-9
            except ValueError:
                same = x[col] == y[col]
            if not same:
                out.append(f"{col} at t = {x['t']}")
                break
    return out


def _rejected(metrics_path: Path) -> int:
    metrics = json.loads(metrics_path.read_text())
    return sum(e.get("rejected", 0) or 0 for e in metrics["nodes"].values())


def _logs_say_enclave(out: Path) -> dict[str, str]:
    found = {}
    for log in (out / "logs").glob("*.log"):
        for line in log.read_text(errors="replace").splitlines():
            if "Found security directory" in line:
                found[log.stem] = line.rsplit("enclaves", 1)[-1].strip()
    return found


def test_a_secured_sync_run_equals_lockstep(tmp_path, keystore):
    common = dict(scenario=SCENARIO, duration_s=2.0, plots=False)
    run(RunRequest(out=tmp_path / "lock", **common))
    run(RunRequest(out=tmp_path / "sec", backend="rclpy", clock="sync", secure=True, keystore=keystore, **common))
    assert _differences(tmp_path / "lock" / "timeseries.csv", tmp_path / "sec" / "timeseries.csv") == []
    names = node_names(load_scenario(SCENARIO))
    assert _logs_say_enclave(tmp_path / "sec") == {
        **{n: f"/vshp/{n}" for n in names}, "vshp_recorder": "/vshp/recorder"}
    policy = (tmp_path / "sec" / "security_policy.xml").read_text()
    assert policy == security.policy_xml(_schedule())


def _spoofer(seconds: float, env: dict[str, str]) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, str(HERE / "secure_spoofer.py"), str(seconds)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    time.sleep(1.0)  # discovered before the run's nodes come up
    return proc


def _spoofer_report(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def _dds_listener(env: dict[str, str]) -> subprocess.Popen:
    """A dds-backend participant (pip cyclonedds: no security plugins) that waits for one
    plant measurement."""
    return subprocess.Popen([sys.executable, "-m", "vshp_ros.transport.dds.probe", "echo", "/vshp/plant/measurement",
                             "--count", "1", "--timeout", "60"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_unsecured_rclpy_and_dds_processes_are_heard_without_security_and_not_at_all_with_it(tmp_path, keystore):
    common = dict(scenario=SCENARIO, duration_s=2.0, plots=False)
    run(RunRequest(out=tmp_path / "lock", **common))
    env = child_env()
    for var in security.SECURITY_ENV:
        env.pop(var, None)
    # control experiment: the same spoofer against an unsecured run is heard, a dds node hears it.
    # The run's nodes (a run id) reject every message on an input while a writer outside the
    # run is matched on it (rclpy_adapter/trust.py): their sync barrier waits out its timeouts
    # meanwhile, so this spoofer sends 20 s only (into the run's start), and the run then goes on
    proc, listener = _spoofer(20.0, env), _dds_listener(env)
    try:
        run(RunRequest(out=tmp_path / "open", backend="rclpy", clock="sync", **common))
    finally:
        proc.terminate()
    heard_open = _differences(tmp_path / "lock" / "timeseries.csv", tmp_path / "open" / "timeseries.csv")
    assert heard_open or _rejected(tmp_path / "open" / "metrics.json") > 0
    out, err = listener.communicate(timeout=120)
    assert '"omega"' in out, err  # the dds participant read the unsecured plant
    # secured: nothing changes, no node so much as receives (and rejects) a message, and the
    # dds participant (no security plugins) cannot read the plant
    proc, listener = _spoofer(40.0, env), _dds_listener(env)
    try:
        run(RunRequest(out=tmp_path / "sec", backend="rclpy", clock="sync", secure=True, keystore=keystore,
                       **common))
    finally:
        time.sleep(0.5)
        report = _spoofer_report(proc)
        listener.terminate()
    assert _differences(tmp_path / "lock" / "timeseries.csv", tmp_path / "sec" / "timeseries.csv") == []
    assert _rejected(tmp_path / "sec" / "metrics.json") == 0
    assert report["sent"] > 100 and report["clock_heard"] == 0  # it could not even read the plant's clock
    out, _ = listener.communicate(timeout=60)
    assert '"omega"' not in out


# rerun: rclpy realtime misses ticks under load (issue 16 item 8, open); the bounds stay as they are
@pytest.mark.flaky(reruns=2, reruns_delay=5)
def test_a_secured_realtime_run_tracks_lockstep(tmp_path, keystore):
    common = dict(scenario=SCENARIO, duration_s=6.0, plots=False)
    lock = run(RunRequest(out=tmp_path / "lock", **common))
    rt = run(RunRequest(out=tmp_path / "rt", backend="rclpy", clock="realtime", secure=True, keystore=keystore,
                        **common))
    tracking = compare(lock.timeseries, rt.timeseries)
    assert tracking.failures() == [], tracking.as_dict()


PLL_TRIES_SETPOINTS = """
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from vshp_ros import messages as m
from vshp_ros.nodes import base
from vshp_ros.transport.rclpy_adapter.convert import ros_class
rclpy.init(args=["--ros-args", "--enclave", "/vshp/pll_estimator"])
node = rclpy.create_node("pll_estimator", namespace="/vshp")  # where the real node is
node.create_publisher(ros_class(m.FREQUENCY_ESTIMATE), base.FREQUENCY, 10)
print("own output: allowed", flush=True)
try:
    node.create_publisher(ros_class(m.SETPOINTS), base.SETPOINTS, 10)
    print("setpoints: allowed", flush=True)
except RCLError as err:
    print("setpoints: refused", err, flush=True)
"""


def test_the_plls_enclave_cannot_publish_setpoints(keystore):
    env = {**child_env(), **security.secure_env(keystore)}
    done = subprocess.run([sys.executable, "-c", PLL_TRIES_SETPOINTS], env=env, capture_output=True, text=True,
                          timeout=60)
    assert "own output: allowed" in done.stdout, done.stderr
    assert "setpoints: refused" in done.stdout, done.stdout + done.stderr
    assert "Failed to create publisher" in done.stdout and "rt/vshp/setpoints" in done.stdout  # the DDS refusal


def _ros2(args: list[str], keystore: Path, enclave: str, timeout_s: float) -> subprocess.CompletedProcess:
    """A ROS 2 command line tool in `enclave` (rcl's override variable: ros2cli takes no --enclave)."""
    env = {**child_env(), **security.secure_env(keystore), "ROS_SECURITY_ENCLAVE_OVERRIDE": enclave}
    return subprocess.run(["ros2", *args], env=env, capture_output=True, text=True, timeout=timeout_s)


def test_ros2_tools_in_the_recorders_and_operators_enclaves(tmp_path, keystore):
    """`ros2 bag record` (launch record:=true) in the recorder's enclave records every topic;
    `ros2 topic echo` in the operator's enclave reads the plant, `ros2 topic pub` of setpoints
    there is refused."""
    bag = tmp_path / "bag"
    cmd = ["ros2", "launch", "vshp_ros", "vshp.launch.py", f"scenario:={SCENARIO}", "duration:=6", "secure:=true",
           f"keystore:={keystore}", "record:=true", f"bag:={bag}"]
    launch = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    try:
        echo = _ros2(["topic", "echo", "--no-daemon", "--once", "/vshp/plant/measurement",
                      "vshp_msgs/msg/PlantMeasurement"], keystore, "/vshp/operator", 120)
        pub = _ros2(["topic", "pub", "--once", "/vshp/setpoints", "vshp_msgs/msg/Setpoints", "{g_ref: 1.3}"],
                    keystore, "/vshp/operator", 60)
        out, _ = launch.communicate(timeout=300)
    finally:
        launch.kill()
        subprocess.run(["ros2", "daemon", "stop"], capture_output=True, timeout=30)
    assert launch.returncode == 0, out[-3000:]
    assert "enclaves/vshp/recorder" in out
    assert "omega:" in echo.stdout, echo.stdout[-1000:] + echo.stderr[-1000:]
    assert pub.returncode != 0 and "Failed to create publisher" in pub.stdout + pub.stderr
    import yaml

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    outputs = {(t, qos) for n in _schedule().nodes for t, _, qos in n.outputs}
    produced = {t for t, _ in outputs}
    assert produced <= set(counts), produced - set(counts)
    # every regular topic holds messages; event topics (latched: transfers, trips) are in the bag
    assert all(counts[t] > 0 for t, qos in outputs if qos != "latched"), counts


def test_a_keystore_of_another_domain_is_exit_2_before_anything_starts(tmp_path, keystore):
    other = str(security.domain_id() + 1 if security.domain_id() < security.MAX_SECURE_DOMAIN_ID else 0)
    env = {**child_env(), "ROS_DOMAIN_ID": other}
    done = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "run", SCENARIO, "--backend", "rclpy", "--secure",
                           "--keystore", str(keystore), "--duration", "1", "--out", str(tmp_path / "run")],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and f"not {other}" in done.stderr
    assert not (tmp_path / "run.partial").exists() and not (tmp_path / "run").exists()
    assert os.environ.get("ROS_DOMAIN_ID", "0") != other
