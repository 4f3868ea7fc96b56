"""/diagnostics on a ROS 2 Jazzy machine (issue 16 item 2; workspace built and sourced, run by
`colcon test`, see docs/ros2.md):

- `ros2 topic echo /diagnostics` sees the DiagnosticArray of a `--backend dds` node (the dds
  backend speaks the ROS 2 wire: rt/diagnostics, diagnostic_msgs::msg::dds_::DiagnosticArray_);
- an rclpy subscriber of diagnostic_msgs receives every dds node's array;
- a `--backend rclpy` run's nodes publish it too, and its bag holds every node's arrays.

Not collected by the pip-side suite (the file name does not match test_*.py). Waits are
bounded generously; nothing is timed.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
diagnostic_msgs = pytest.importorskip("diagnostic_msgs.msg")
if shutil.which("ros2") is None:
    pytest.skip("the ros2 command is not on PATH (source the workspace)", allow_module_level=True)

from diagnostics_support import check_final_arrays  # noqa: E402 - test/: on the path (its conftest.py)

from vshp_ros.bag import read_messages  # noqa: E402
from vshp_ros.config import resolve  # noqa: E402
from vshp_ros.nodes.registry import create_nodes  # noqa: E402
from vshp_ros.orchestrator import RunRequest, run  # noqa: E402
from vshp_ros.transport.diagnostics import TOPIC  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 180.0
os.environ.setdefault("ROS_DOMAIN_ID", str(120 + os.getpid() % 40))
os.environ.setdefault("CYCLONEDDS_URI", (REPO / "config" / "cyclonedds-loopback.xml").as_uri())
NODES = ("plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller", "pid_governor", "vsg_controller")


@contextlib.contextmanager
def _dds_run(tmp_path: Path, duration_s: float = 60.0):
    """A realtime `vshp run --backend dds` in the background, stopped (SIGINT) on exit."""
    log = tmp_path / "run.log"
    proc = subprocess.Popen([sys.executable, "-m", "vshp_ros.cli", "run", "steady", "--backend", "dds", "--clock",
                             "realtime", "--duration", str(duration_s), "--no-plots", "-q", "--out",
                             str(tmp_path / "run")], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        yield proc, log
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_ros2_topic_echo_sees_a_dds_nodes_diagnostics(tmp_path):
    with _dds_run(tmp_path) as (proc, log):
        echo = subprocess.run(["ros2", "topic", "echo", "--once", "--no-daemon", TOPIC,
                               "diagnostic_msgs/msg/DiagnosticArray"], capture_output=True, text=True,
                              timeout=WAIT_S)
        assert proc.poll() is None, log.read_text()
    assert echo.returncode == 0, echo.stderr
    out = echo.stdout
    assert "status:" in out and "level:" in out and "values:" in out, out
    assert any(f"name: '{n}: timing'" in out or f"name: {n}: timing" in out for n in NODES), out


def test_an_rclpy_subscriber_gets_every_dds_nodes_array(tmp_path):
    rclpy.init()
    seen: dict[str, set[int]] = {}
    try:
        node = rclpy.create_node("diagnostics_listener")

        def on_array(msg) -> None:
            for s in msg.status:
                seen.setdefault(s.name.split(":")[0], set()).add(int.from_bytes(s.level, "little")
                                                                 if isinstance(s.level, bytes) else int(s.level))

        node.create_subscription(diagnostic_msgs.DiagnosticArray, TOPIC, on_array, 10)
        with _dds_run(tmp_path) as (proc, log):
            end = time.monotonic() + WAIT_S
            while time.monotonic() < end and not set(NODES) <= seen.keys():
                assert proc.poll() is None, log.read_text()
                rclpy.spin_once(node, timeout_sec=0.2)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert set(NODES) <= seen.keys(), seen
    assert all(levels <= {0, 1, 2, 3} for levels in seen.values()), seen


def test_an_rclpy_run_publishes_diagnostics_into_its_bag(tmp_path):
    """Its bag holds every node's arrays, each node's final one (after its last tick, stamped
    with it, with its report's counters) too: 300 ticks take about a second of wall time, less
    than the 1 Hz period, and the recorder waits for the final arrays."""
    res = run(RunRequest("load-step-1pct", tmp_path / "run", backend="rclpy", duration_s=3.0, plots=False))
    arrays = [msg for _, msg in read_messages(res.out / "bag", [TOPIC])]
    names = {s.name for arr in arrays for s in arr.status}
    for n in ("plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller", "vsg_controller"):
        assert {f"{n}: inputs", f"{n}: timing"} <= names, names
    assert {"plant_simulator: plant", "mpc_controller: mpc", "vsg_controller: vsg"} <= names
    scenario, cfg = resolve("load-step-1pct")
    last = {node.name: 300 // node.period_ticks * node.period_ticks for node in create_nodes(cfg, scenario)}
    check_final_arrays(res.out / "bag", res.metrics["nodes"], last, 0.01)
