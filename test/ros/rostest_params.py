"""ROS 2 parameters and names of a running `ros2 launch vshp_ros vshp.launch.py` (ROS 2 Jazzy
machine, workspace built and sourced; run by `colcon test`, see docs/ros2.md):

- a live change of an allowed parameter (pid_governor.rate_max_per_s) shows in the bag: the
  governor's g* moves no faster than the new limit from then on; it is logged;
- a refused change (vsg.droop: the MPC's model uses it; an invalid g_ref_min; a read-only
  period_s) returns its reason, and `ros2 param get` still shows the old value;
- a params_file with `/**/NAME` sections reaches the namespaced nodes; one with a bare `NAME:`
  section (rcl would drop it) stops the launch, naming it;
- each node lists only its own parameters and the shared groups its model reads;
- two stacks under two namespaces on one domain run side by side, each with its own topics.

Not collected by the pip-side suite (the file name does not match test_*.py). Waits are
generous bounds for a loaded machine; nothing is timed.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("vshp_msgs")
if shutil.which("ros2") is None:
    pytest.skip("the ros2 command is not on PATH (source the workspace)", allow_module_level=True)

from vshp_ros import messages as m  # noqa: E402
from vshp_ros.bag import message_counts, read_messages  # noqa: E402
from vshp_ros.nodes import base as topics  # noqa: E402
from vshp_ros.transport.rclpy_adapter.convert import ros_class  # noqa: E402
from vshp_ros.transport.rclpy_adapter.node import qos_profile  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 240.0
os.environ.setdefault("ROS_DOMAIN_ID", str(160 + os.getpid() % 40))
os.environ.setdefault("CYCLONEDDS_URI", (REPO / "config" / "cyclonedds-loopback.xml").as_uri())
NEW_RATE = 0.1  # pu/s: half the configured 0.2 (the load step asks for 0.2 in its first seconds)


def _launch(log: Path, **args: str) -> subprocess.Popen:
    cmd = ["ros2", "launch", "vshp_ros", "vshp.launch.py", *[f"{k}:={v}" for k, v in args.items()]]
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)


def _wait(proc: subprocess.Popen, timeout: float = WAIT_S) -> int:
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            return proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            return proc.wait()


def _param(*args: str) -> str:
    """`ros2 param ...` output (a refused set exits 0 and says why on stdout)."""
    out = subprocess.run(["ros2", "param", *args, "--no-daemon"], capture_output=True, text=True, timeout=120)
    return out.stdout + out.stderr


def _first_message(topic: str, typename: str, proc: subprocess.Popen, log: Path) -> None:
    """Wait until `topic` carries a message: the run has started."""
    node = rclpy.create_node("vshp_params_test")
    got: list = []
    node.create_subscription(ros_class(typename), topic, got.append, qos_profile("data"))
    try:
        end = time.monotonic() + WAIT_S
        while not got and time.monotonic() < end:
            assert proc.poll() is None, log.read_text()[-3000:]
            rclpy.spin_once(node, timeout_sec=0.2)
        assert got, f"nothing on {topic}:\n{log.read_text()[-3000:]}"
    finally:
        node.destroy_node()


@pytest.fixture(scope="module", autouse=True)
def _rclpy():
    rclpy.init()
    yield
    rclpy.shutdown()


#: the PID governor's 1 % load step, at 40 s: the live change lands before it (once the loop runs)
STEP_AT_S = 60.0
SCENARIO = f"""description: load-step-1pct-pid with the load step at {STEP_AT_S} s
duration_s: {STEP_AT_S + 40.0}
controller: pid
parameters:
  vsg.droop: 0.01
events:
  - {{t_s: {STEP_AT_S}, kind: load_step, target: bus7, value_mw: -160.0, fraction: 0.0}}
"""


def _windowed_rate(t: np.ndarray, g: np.ndarray, window_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(start, |g(start + window) - g(start)| / window) over windows of the series: in realtime
    consecutive stamps jitter (a step may use a measurement two periods newer), a second does not."""
    j = np.searchsorted(t, t + window_s)
    ok = j < len(t)
    i, j = np.flatnonzero(ok), j[ok]
    return t[i], np.abs(g[j] - g[i]) / (t[j] - t[i])


def test_live_and_refused_parameter_changes_on_a_running_launch(tmp_path):
    ns = "params_live"
    scenario = tmp_path / "late-step-pid.yaml"
    scenario.write_text(SCENARIO)
    user = tmp_path / "user.yaml"
    user.write_text("/**/vsg_controller:\n  ros__parameters:\n    stale_after_periods: 7\n")
    proc = _launch(tmp_path / "launch.log", scenario=str(scenario), clock="realtime",
                   record="true", bag=str(tmp_path / "bag"), namespace=ns, params_file=str(user))
    try:
        _first_message(f"/{ns}/setpoints", m.SETPOINTS, proc, tmp_path / "launch.log")
        gov, vsg = f"/{ns}/pid_governor", f"/{ns}/vsg_controller"
        # live: validated, applied from the governor's next step
        assert "Set parameter successful" in _param("set", gov, "rate_max_per_s", str(NEW_RATE))
        # the rest at once (each `ros2 param` start takes seconds on a loaded machine)
        asks = {"refused": ("set", vsg, "vsg.droop", "0.04"),
                "invalid": ("set", gov, "g_ref_min", "1.5"),  # above g_ref_max 1.3: the settings' check
                "read_only": ("set", vsg, "period_s", "0.5"),
                "typed": ("set", gov, "k_p", "abc"),  # fixed types
                "droop": ("get", vsg, "vsg.droop"), "g_ref_min": ("get", gov, "g_ref_min"),
                "rate": ("get", gov, "rate_max_per_s"), "stale": ("get", vsg, "stale_after_periods"),
                "list": ("list", vsg)}
        with ThreadPoolExecutor(len(asks)) as pool:
            said = dict(zip(asks, pool.map(lambda a: _param(*a), asks.values()), strict=True))
        # refused with the reason; the old value stays
        assert "Setting parameter failed" in said["refused"] and "MPC's prediction model" in said["refused"], said
        assert "Setting parameter failed" in said["invalid"] and "g_ref_max" in said["invalid"], said
        assert "read-only" in said["read_only"], said
        assert "Wrong parameter type" in said["typed"], said
        assert "Double value is: 0.01" in said["droop"], said
        assert "Double value is: 0.1" in said["g_ref_min"], said
        assert f"Double value is: {NEW_RATE}" in said["rate"], said
        assert "Integer value is: 7" in said["stale"], said  # the params_file's
        listed = said["list"].split()
        assert "vsg.droop" in listed and "period_s" in listed
        assert not any(p.startswith(("grid.", "tso.", "plant.waterway.")) for p in listed), listed
    finally:
        rc = _wait(proc)
    log = (tmp_path / "launch.log").read_text()
    assert rc == 0, log[-3000:]
    assert f"parameter rate_max_per_s: 0.2 -> {NEW_RATE}, from the next step" in log
    # the bag: after the load step g* of the governor (50 Hz) slews at the new limit, 0.1 pu/s,
    # where the configured 0.2 pu/s would have let it close twice as fast
    sp = [(m.stamp_ns(msg) * 1e-9, msg.g_ref) for _, msg in read_messages(tmp_path / "bag", [topics.SETPOINTS],
                                                                          namespace=f"/{ns}")]
    t, g = np.array(sp).T
    start, rate = _windowed_rate(t, g)
    after = start >= STEP_AT_S - 1.0
    assert after.sum() > 100 and start[0] < STEP_AT_S - 20.0, (start[0], after.sum())
    assert rate[after].max() <= NEW_RATE * 1.25, rate[after].max()
    assert rate[after].max() >= NEW_RATE * 0.8, rate[after].max()  # the limit is what holds g* back


def test_a_params_file_section_that_matches_no_node_stops_the_launch(tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text("vsg_controller:\n  ros__parameters:\n    stale_after_periods: 7\n")
    proc = _launch(tmp_path / "launch.log", scenario="load-step-1pct", params_file=str(user))
    rc = _wait(proc)
    log = (tmp_path / "launch.log").read_text()
    assert rc != 0 and "section 'vsg_controller' matches no node" in log and "/**/vsg_controller" in log, log


def test_two_stacks_in_two_namespaces_on_one_domain_run_side_by_side(tmp_path):
    procs = {ns: _launch(tmp_path / f"{ns}.log", scenario="load-step-1pct", duration="2.0", record="true",
                         bag=str(tmp_path / ns), namespace=ns) for ns in ("stack_a", "stack_b")}
    rcs = {ns: _wait(p, 600) for ns, p in procs.items()}
    for ns, rc in rcs.items():
        assert rc == 0, (tmp_path / f"{ns}.log").read_text()[-3000:]
    series = {}
    for ns, other in (("stack_a", "stack_b"), ("stack_b", "stack_a")):
        counts = message_counts(tmp_path / ns)
        # 201 ticks of 2 s at 10 ms (a launch recording may miss the first ones: issue 16 item 7)
        assert counts.get(f"/{ns}/plant/measurement", 0) >= 190, counts
        assert not any(t.startswith(f"/{other}/") for t in counts), counts
        series[ns] = {m.stamp_ns(msg): msg.omega for _, msg in
                      read_messages(tmp_path / ns, [topics.MEASUREMENT], namespace=f"/{ns}")}
    common = series["stack_a"].keys() & series["stack_b"].keys()
    assert len(common) >= 190
    # the same run, neither disturbed by the other (sync: the numbers do not depend on timing)
    assert all(series["stack_a"][k] == series["stack_b"][k] for k in common)


def test_nodes_splits_one_stack_over_two_launches(tmp_path):
    """`nodes:=` starts part of the run on this host (issue 15): two launches, as two hosts of
    one domain would run them, make one loop; each ends when its nodes have."""
    halves = {"host_a": "plant_simulator,pll_estimator,kalman_filter",
              "host_b": "mpc_controller,pid_governor,vsg_controller"}
    procs = {host: _launch(tmp_path / f"{host}.log", scenario="load-step-1pct", duration="2.0", nodes=nodes)
             for host, nodes in halves.items()}
    rcs = {host: _wait(p, 600) for host, p in procs.items()}
    for host, nodes in halves.items():
        log = (tmp_path / f"{host}.log").read_text()
        assert rcs[host] == 0, log[-3000:]
        started = set(re.findall(r"\[INFO\] \[(\w+)-\d+\]: process started", log))
        assert started == {*nodes.split(","), "vshp_lifecycle_manager"}, started  # and its manager
