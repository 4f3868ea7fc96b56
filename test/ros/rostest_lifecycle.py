"""Lifecycle and shutdown of `ros2 launch vshp_ros vshp.launch.py` (ROS 2 Jazzy machine,
workspace built and sourced; run by `colcon test`, see docs/ros2.md):

- SIGINT ends every process with exit 0 and no traceback, in 20 of 20 launches, sent at
  different moments (while the nodes configure, form the graph and run), to the
  launch alone (it forwards SIGINT) or to its whole process group (Ctrl-C in a terminal);
  no `vshp_launch_*` folder is left in the temporary directory;
- the nodes are managed nodes: `ros2 lifecycle get` shows them active once the launch's
  manager has driven them; `ros2 lifecycle set /mpc_controller deactivate` mid-run stops the
  MPC's requests and the governor's fallback takes over /vshp/setpoints (source "fallback",
  docs/architecture.md §11); activating it again hands control back;
- a sync launch with record:=true, run to its end, holds every tick of the 10 ms topics in its
  bag (the plant's tick 0 waits for `ros2 bag record`'s own subscriptions).

Not collected by the pip-side suite (no test_*.py name). Waits bound a failure; nothing is timed.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("vshp_msgs")
if shutil.which("ros2") is None:
    pytest.skip("the ros2 command is not on PATH (source the workspace)", allow_module_level=True)

from vshp_ros import messages as m  # noqa: E402
from vshp_ros.bag import message_counts  # noqa: E402
from vshp_ros.nodes import base as topics  # noqa: E402
from vshp_ros.transport.rclpy_adapter.convert import ros_class  # noqa: E402
from vshp_ros.transport.rclpy_adapter.node import qos_profile  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 180.0
LAUNCHES = 20
NODES = 6  # of the load-step-1pct scenario
os.environ.setdefault("ROS_DOMAIN_ID", str(160 + os.getpid() % 40))
os.environ.setdefault("CYCLONEDDS_URI", (REPO / "config" / "cyclonedds-loopback.xml").as_uri())


def _launch(log: Path, tmp: Path, *args: str) -> subprocess.Popen:
    tmp.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(["ros2", "launch", "vshp_ros", "vshp.launch.py", "scenario:=load-step-1pct", *args],
                            stdout=log.open("w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, env={**os.environ, "TMPDIR": str(tmp)})


def _wait(proc: subprocess.Popen) -> int:
    try:
        return proc.wait(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise


def _ros2(*args: str) -> str:
    return subprocess.run(["ros2", *args], capture_output=True, text=True, timeout=120).stdout


def test_sigint_ends_every_launch_cleanly(tmp_path):
    for i in range(LAUNCHES):
        log, tmp = tmp_path / f"launch{i}.log", tmp_path / f"tmp{i}"
        proc = _launch(log, tmp, "clock:=realtime", "duration:=60")
        # once a node has logged its configure line (the manager configures once every node's
        # services are up: before, a process may still be in Python's own start and setuptools'
        # entry point lookup, which no handler of ours can cover), at moments the others
        # configure, the graph forms, the run goes on
        configured = 1 if i % 5 == 0 else NODES
        end = time.monotonic() + WAIT_S
        while time.monotonic() < end and log.read_text().count("clock, ticks 0..") < configured:
            assert proc.poll() is None, log.read_text()
            time.sleep(0.1)
        time.sleep((i % 5) * 2.0)
        assert proc.poll() is None, log.read_text()
        if i % 2:
            os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: every process of the group
        else:
            proc.send_signal(signal.SIGINT)  # the launch alone: it signals its processes
        code = _wait(proc)
        text = log.read_text()
        assert code == 0, text
        for bad in ("Traceback", "KeyboardInterrupt", "process has died", "exit code"):
            assert bad not in text, f"launch {i}: {bad}\n{text}"
        assert not list(tmp.glob("vshp_launch_*")), f"launch {i} left its temporary folder"


class WatchedLaunch:
    """A realtime launch with an rclpy subscriber on /vshp/setpoints: `got` holds (arrival,
    source) of every setpoint; `spin_until` spins until a condition holds (the launch alive)."""

    def __init__(self, tmp_path: Path, node_name: str):
        rclpy.init()
        self.node = rclpy.create_node(node_name)
        self.got: list = []
        self.node.create_subscription(ros_class(m.SETPOINTS), topics.SETPOINTS,
                                      lambda msg: self.got.append((time.monotonic(), msg.source)),
                                      qos_profile("data", 1000))
        self.log = tmp_path / "launch.log"
        self.proc = _launch(self.log, tmp_path / "tmp", "clock:=realtime", "duration:=120")

    def spin_until(self, done, what: str) -> None:
        end = time.monotonic() + WAIT_S
        while not done() and time.monotonic() < end:
            assert self.proc.poll() is None, self.log.read_text()
            rclpy.spin_once(self.node, timeout_sec=0.1)
        assert done(), f"{what}\n{self.log.read_text()[-3000:]}"

    def first(self, source: str, after: float) -> float:
        return next(t for t, s in self.got if s == source and t > after)

    def stop(self) -> int:
        """SIGINT to the launch; its exit code."""
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(signal.SIGINT)
        try:
            return _wait(self.proc)
        finally:
            self.node.destroy_node()
            rclpy.try_shutdown()


def test_deactivating_the_mpc_hands_control_to_the_governors_fallback(tmp_path):
    w = WatchedLaunch(tmp_path, "vshp_lifecycle_test")
    try:
        w.spin_until(lambda: sum(s == "mpc" for _, s in w.got) >= 20, "the MPC in control")
        assert "active [3]" in _ros2("lifecycle", "get", "/vshp/mpc_controller")
        assert "active [3]" in _ros2("lifecycle", "get", "/vshp/plant_simulator")
        assert "Transitioning successful" in _ros2("lifecycle", "set", "/vshp/mpc_controller", "deactivate")
        off = time.monotonic()
        assert "inactive [2]" in _ros2("lifecycle", "get", "/vshp/mpc_controller")
        w.spin_until(lambda: any(s == "fallback" and t > off for t, s in w.got), "the fallback taking over")
        taken = w.first("fallback", off)
        w.spin_until(lambda: sum(t > taken for t, _ in w.got) >= 20, "setpoints after the takeover")
        assert {s for t, s in w.got if t > taken} == {"fallback"}  # the governor keeps control
        assert "Transitioning successful" in _ros2("lifecycle", "set", "/vshp/mpc_controller", "activate")
        on = time.monotonic()
        w.spin_until(lambda: any(s == "mpc" and t > on for t, s in w.got), "the MPC back in control")
    finally:
        code = w.stop()
    assert code == 0, w.log.read_text()


def test_a_killed_mpc_is_respawned_and_takes_control_back(tmp_path):
    """Issue 14 item 3 on ROS 2: in a realtime launch, launch_ros respawns a SIGKILLed
    mpc_controller (respawn, config/transport.yaml dds_transport.restart); meanwhile the
    governor's fallback holds the unit, and the respawned MPC, which starts itself, gets
    control back after its healthy time."""
    w = WatchedLaunch(tmp_path, "vshp_respawn_test")

    def mpc_pids() -> set[int]:
        out = subprocess.run(["pgrep", "-g", str(w.proc.pid), "-f", "__node:=mpc_controller"],
                             capture_output=True, text=True).stdout
        return {int(p) for p in out.split()}

    try:
        w.spin_until(lambda: sum(s == "mpc" for _, s in w.got) >= 20, "the MPC in control")
        (first,) = mpc_pids()
        os.kill(first, signal.SIGKILL)
        killed = time.monotonic()
        w.spin_until(lambda: any(s == "fallback" and t > killed for t, s in w.got), "the fallback taking over")
        taken = w.first("fallback", killed)
        w.spin_until(lambda: bool(mpc_pids() - {first}), "mpc_controller respawned")
        w.spin_until(lambda: any(s == "mpc" and t > taken for t, s in w.got), "the respawned MPC back in control")
        back = w.first("mpc", taken)
        # never without a governor: setpoints kept coming from the kill to the return
        during = [t for t, _ in w.got if killed < t < back]
        gaps = [b - a for a, b in zip([killed, *during], [*during, back], strict=True)]
        assert max(gaps) < 2.0, (max(gaps), len(during))
        print(f"fallback {taken - killed:.2f} s after the kill, MPC back after {back - killed:.2f} s, "
              f"{len(during)} setpoints between, longest gap {max(gaps):.3f} s")
    finally:
        code = w.stop()
    text = w.log.read_text()
    assert code == 0, text
    # launch_ros started the one mpc_controller action twice: the respawn
    assert len(re.findall(r"\[mpc_controller-\d+\]: process started with pid", text)) == 2, text[-3000:]


def test_a_sync_launch_recording_holds_every_tick(tmp_path):
    bag = tmp_path / "bag"
    proc = _launch(tmp_path / "launch.log", tmp_path / "tmp", "clock:=sync", "duration:=5", "record:=true",
                   f"bag:={bag}")
    assert _wait(proc) == 0, (tmp_path / "launch.log").read_text()
    counts = message_counts(bag)
    for topic in (topics.MEASUREMENT, topics.STATE, topics.FREQUENCY, topics.POWER_BALANCE, topics.VSG_COMMAND):
        assert counts[topic] == 501, (topic, counts)  # ticks 0..500 of 10 ms
