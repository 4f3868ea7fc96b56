"""The ROS 2 command-line tools on the vshp_ros nodes, over real topics (ROS 2 Jazzy machine,
workspace built and sourced; run by `colcon test`, see docs/ros2.md):

- `ros2 run` of each node with its parameter files, alone: it joins the graph, `ros2 param
  get` and `ros2 param describe` work on it, SIGINT stops it with exit 0;
- `ros2 topic info -v` shows the QoS of the QoS table (docs/architecture.md §5);
- `ros2 bag play` of a `--backend dds` run's bag reaches an rclpy subscriber;
- `vshp results` of a bag that `ros2 bag record` made of a `--backend dds` run gives the
  run's own timeseries.csv;
- a mixed loop, some nodes rclpy (`ros2 run`), the rest `vshp node NAME --backend dds`
  processes, in both directions, equals the in-process lockstep run in sync.

Not collected by the pip-side suite (the file name does not match test_*.py). Each wait is
bounded generously (a loaded machine starts Python processes slowly); nothing is timed.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("vshp_msgs")
if shutil.which("ros2") is None:
    pytest.skip("the ros2 command is not on PATH (source the workspace)", allow_module_level=True)

from vshp_ros import messages as m  # noqa: E402
from vshp_ros.bag import custom_data as bag_custom_data  # noqa: E402
from vshp_ros.bag import message_counts, read_messages  # noqa: E402
from vshp_ros.config import resolve  # noqa: E402
from vshp_ros.nodes import base as topics  # noqa: E402
from vshp_ros.nodes.registry import ENTRIES, node_names  # noqa: E402
from vshp_ros.orchestrator import RunRequest, run  # noqa: E402
from vshp_ros.paths import config_dir  # noqa: E402
from vshp_ros.results import Recorder, Timeseries  # noqa: E402
from vshp_ros.transport.rclpy_adapter.convert import ros_class  # noqa: E402
from vshp_ros.transport.rclpy_adapter.node import qos_profile  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 120.0
os.environ.setdefault("ROS_DOMAIN_ID", str(120 + os.getpid() % 40))
os.environ.setdefault("CYCLONEDDS_URI", (REPO / "config" / "cyclonedds-loopback.xml").as_uri())
SCENARIO_OF = {"pid_governor": "gen-trip-pid"}  # a node runs only in a scenario that has it


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)


def _stop(proc: subprocess.Popen, sig: int = signal.SIGINT) -> int:
    """Signal the process group (ros2 run starts the node as its child); the exit status."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
    try:
        return proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.wait()


def _ros2(*args: str) -> str:
    return subprocess.run(["ros2", *args], capture_output=True, text=True, timeout=120, check=True).stdout


def _wait_for_node(name: str, proc: subprocess.Popen, log: Path) -> None:
    end = time.monotonic() + WAIT_S
    while time.monotonic() < end:
        assert proc.poll() is None, log.read_text()
        if f"/vshp/{name}" in _ros2("node", "list", "--no-daemon", "--spin-time", "1").split():
            return
        time.sleep(0.5)
    raise AssertionError(f"/{name} never appeared; log:\n{log.read_text()}")


def _params_files(name: str) -> list[str]:
    cfg = config_dir()
    files = [cfg / "plant.yaml"] + ([cfg / ENTRIES[name].yaml] if ENTRIES[name].yaml != "plant.yaml" else [])
    return [arg for f in files for arg in ("--params-file", str(f))]


@pytest.mark.parametrize("name", list(ENTRIES))
def test_ros2_run_of_each_node_alone_with_its_params_file(name, tmp_path):
    log = tmp_path / f"{name}.log"
    cmd = ["ros2", "run", "vshp_ros", name, "--ros-args", *_params_files(name), "-p", "use_sim_time:=true",
           "-p", f"runtime.scenario:={SCENARIO_OF.get(name, 'load-step-1pct')}",
           "-p", "runtime.discovery_timeout_s:=600.0"]
    proc = _start(cmd, log)
    try:
        _wait_for_node(name, proc, log)
        period = _ros2("param", "get", "--no-daemon", f"/vshp/{name}", "period_s")
        assert re.search(r"Double value is: \d", period), period
        described = _ros2("param", "describe", "--no-daemon", f"/vshp/{name}", "period_s")
        assert "Description: " in described and "unit: s" in described, described
        assert "Min value: 0" in described, described
        assert "True" in _ros2("param", "get", "--no-daemon", f"/vshp/{name}", "use_sim_time")
        if name == "plant_simulator":
            _check_qos_table()
    finally:
        rc = _stop(proc)
    assert rc == 0, log.read_text()


def _check_qos_table() -> None:
    """`ros2 topic info -v` of the plant's topics: data reliable/volatile/keep last 10, /clock
    best effort/depth 1, events reliable/transient local."""
    def info(topic: str) -> str:
        return " ".join(_ros2("topic", "info", "-v", "--no-daemon", topic).split())

    data, clock, events = info(topics.MEASUREMENT), info(topics.CLOCK), info(topics.EVENTS)
    assert "Node name: plant_simulator" in data and f"Topic type: {m.PLANT_MEASUREMENT}" in data
    assert "Reliability: RELIABLE" in data and "Durability: VOLATILE" in data, data
    assert "History (Depth): KEEP_LAST (10)" in data, data
    assert "Reliability: BEST_EFFORT" in clock and "History (Depth): KEEP_LAST (1)" in clock, clock
    assert "Reliability: RELIABLE" in events and "Durability: TRANSIENT_LOCAL" in events, events


def test_vshp_runs_in_the_workspace_through_ros2_run(tmp_path):
    """`vshp` is not on PATH in a colcon workspace; `ros2 run vshp_ros vshp` is (docs/ros2.md)."""
    assert "vshp_ros vshp" in _ros2("pkg", "executables", "vshp_ros").splitlines()
    out = tmp_path / "rclpy_run"
    proc = subprocess.run(["ros2", "run", "vshp_ros", "vshp", "run", "steady", "--backend", "rclpy", "--duration", "1",
                           "--out", str(out), "--no-plots", "-q"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert len((out / "timeseries.csv").read_text().splitlines()) == 1 + 101


def test_vshp_results_of_a_ros2_bag_record_of_a_dds_run_equal_the_run(tmp_path):
    """rosbag2's own MCAP writer, log times of arrival: `vshp results` merges by stamp."""
    from vshp_ros.results import RESULT_TOPICS

    recorded = tmp_path / "ros2bag"
    log = tmp_path / "ros2bag.log"
    # the recorder subscribes only to topics it has discovered, with the QoS they offer: a fast
    # sync run may be past its first ticks before then, and a keep-last-10 reader loses a burst.
    # So: the run's QoS with a deep history (as the launch file records), and the run's topics
    # offered by this test's node until the recorder has subscribed to every one
    import json

    from vshp_ros.transport.rclpy_adapter.node import recording_qos
    from vshp_ros.transport.spec import build_spec

    wanted = [e for e in build_spec("load-step-1pct", *resolve("load-step-1pct", {})).schedule.topics()
              if e[0] in RESULT_TOPICS]
    qos_file = tmp_path / "record_qos.yaml"
    qos_file.write_text(json.dumps(recording_qos(wanted)))
    rec = _start(["ros2", "bag", "record", "-s", "mcap", "-o", str(recorded), "--qos-profile-overrides-path",
                  str(qos_file), *RESULT_TOPICS], log)
    rclpy.init()
    advertiser = rclpy.create_node("vshp_test_advertiser")
    for topic, typename, qos in wanted:
        advertiser.create_publisher(ros_class(typename), topic, qos_profile(qos))
    try:
        end = time.monotonic() + WAIT_S
        while "All requested topics are subscribed" not in log.read_text():
            assert rec.poll() is None and time.monotonic() < end, log.read_text()
            rclpy.spin_once(advertiser, timeout_sec=0.2)
        advertiser.destroy_node()
        rclpy.try_shutdown()
        out = tmp_path / "dds_run"
        subprocess.run([sys.executable, "-m", "vshp_ros.cli", "run", "load-step-1pct", "--backend", "dds",
                        "--duration", "3", "--out", str(out), "--no-plots", "-q"], check=True, timeout=600)
        time.sleep(2.0)  # the last messages on their way to the recorder
    finally:
        assert _stop(rec) == 0, log.read_text()
    assert message_counts(recorded)[topics.STATE] == 301, log.read_text()
    res = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "results", str(recorded),
                          "--out", str(tmp_path / "res"), "--scenario", "load-step-1pct"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "res" / "timeseries.csv").read_text() == (out / "timeseries.csv").read_text()
    assert (tmp_path / "res" / "plots" / "panels.png").exists()


def test_ros2_bag_play_of_a_dds_run_reaches_an_rclpy_subscriber(tmp_path):
    out = tmp_path / "dds_run"
    subprocess.run([sys.executable, "-m", "vshp_ros.cli", "run", "steady", "--backend", "dds", "--duration", "2",
                    "--out", str(out), "--no-plots", "-q"], check=True, timeout=600)
    bag = out / "bag"
    in_bag = [msg.header.stamp for _, msg in read_messages(bag, [topics.MEASUREMENT])]
    assert message_counts(bag)[topics.MEASUREMENT] == len(in_bag) == 201
    rclpy.init()
    node = rclpy.create_node("vshp_bag_play_listener")
    got: list = []
    try:  # subscribe first: ros2 bag play exits 0 even when it published nothing
        node.create_subscription(ros_class(m.PLANT_MEASUREMENT), topics.MEASUREMENT, got.append,
                                 qos_profile("data", 1000))
        play = subprocess.Popen(["ros2", "bag", "play", str(bag), "--topics", topics.MEASUREMENT, "--delay", "2"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        end = time.monotonic() + WAIT_S
        while time.monotonic() < end and (play.poll() is None or len(got) < len(in_bag)):
            rclpy.spin_once(node, timeout_sec=0.1)
            if play.poll() is not None and time.monotonic() > end - WAIT_S + 10 and not got:
                break
        assert _stop(play) == 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    assert got, "ros2 bag play published nothing the subscriber saw"
    assert isinstance(got[0], ros_class(m.PLANT_MEASUREMENT))
    stamps = {(s.sec, s.nanosec) for s in in_bag}
    assert {(g.header.stamp.sec, g.header.stamp.nanosec) for g in got} <= stamps
    assert len(got) >= len(in_bag) // 2  # reliable and subscribed before the delay: nearly all


# -- mixed loop ------------------------------------------------------------------------------------
DURATION_S = 2.0
SCENARIO = "load-step-1pct"
MIXES = {
    "plant and pll on rclpy, the rest dds": {"plant_simulator", "pll_estimator"},
    "kalman, mpc and vsg on rclpy, the rest dds": {"kalman_filter", "mpc_controller", "vsg_controller"},
}


@pytest.mark.parametrize("mix", list(MIXES))
def test_a_mixed_rclpy_and_dds_loop_in_sync_equals_lockstep(mix, tmp_path):
    on_rclpy = MIXES[mix]
    ref = run(RunRequest(SCENARIO, tmp_path / "inproc", duration_s=DURATION_S, plots=False))
    scenario, cfg = resolve(SCENARIO, {})
    conf = tmp_path / "config"
    conf.mkdir()
    params = conf / "params.yaml"
    cfg.dump(params)
    bag = tmp_path / "bag"
    runtime = [f"runtime.scenario:={SCENARIO}", f"runtime.duration_s:={DURATION_S}", f"runtime.config_dir:={conf}",
               "runtime.discovery_timeout_s:=600.0", "runtime.timeout_s:=60.0"]

    def rclpy_cmd(name: str, *extra: str) -> list[str]:
        args = [a for p in [*runtime, *extra] for a in ("-p", p)]
        return ["ros2", "run", "vshp_ros", name, "--ros-args", "--params-file", str(params),
                "-p", "use_sim_time:=true", *args]

    def dds_cmd(name: str, *extra: str) -> list[str]:
        return [sys.executable, "-m", "vshp_ros.cli", "node", name, "--backend", "dds", "--params-file", str(params),
                "--scenario", SCENARIO, "--duration", str(DURATION_S), "--clock", "sync",
                "--discovery-timeout", "600", "--sync-timeout", "60", *extra]

    # the recorder (rclpy) first, the plant (time master, waits for everyone) last
    recorder = _start(["python3", "-m", "vshp_ros.transport.rclpy_entry", "recorder", "--ros-args",
                       "--params-file", str(params), *[a for p in [*runtime, f"runtime.bag_path:={bag}"]
                                                         for a in ("-p", p)]], tmp_path / "recorder.log")
    procs = {"recorder": recorder}
    try:
        for name in reversed(node_names(scenario)):
            plant = name == "plant_simulator"
            if name in on_rclpy:
                cmd = rclpy_cmd(name, *(["runtime.expect_recorder:=true"] if plant else []))
            else:
                cmd = dds_cmd(name, "--expect-recorder")  # each dds node waits for its own readers
            procs[name] = _start(cmd, tmp_path / f"{name}.log")
        for name, proc in procs.items():
            try:
                rc = proc.wait(timeout=600)
            except subprocess.TimeoutExpired:
                rc = None
            assert rc == 0, f"{name}: exit {rc}\n" + (tmp_path / f"{name}.log").read_text()[-3000:]
    finally:
        for proc in procs.values():
            _stop(proc)
    # the rclpy recorder notes the run as the dds one does: `vshp results BAG` needs no --scenario
    noted = bag_custom_data(bag)
    assert noted["vshp_ros.scenario"] == SCENARIO
    assert json.loads(noted["vshp_ros.parameters"]) == json.loads(json.dumps(cfg.sections))
    rec = Recorder()
    rec.feed(read_messages(bag))
    ts = Timeseries.from_recorder(rec)
    assert len(ts.cols["t"]) == len(ref.timeseries.cols["t"]) == int(DURATION_S / 0.01) + 1
    for col, values in ref.timeseries.cols.items():
        if col == "mpc_solve_ms":  # a wall-clock figure
            continue
        if np.asarray(values).dtype.kind in "OUS":
            assert list(ts.cols[col]) == list(values), col
        else:
            np.testing.assert_allclose(np.asarray(ts.cols[col], float), np.asarray(values, float), rtol=0,
                                       atol=1e-9, err_msg=col)
