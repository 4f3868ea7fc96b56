"""The rclpy adapter on a ROS 2 Jazzy machine (skipped where rclpy or vshp_msgs is missing).

Run there with Ubuntu 24.04's pytest and the workspace sourced (docs/ros2.md):
    python3 -m pytest test/test_rclpy_node.py
"""

from __future__ import annotations

import csv
import json
import time

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("vshp_msgs")

from msg_samples import sample  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from vshp_ros import messages as m  # noqa: E402
from vshp_ros.config import Config, ConfigError  # noqa: E402
from vshp_ros.nodes import base as topics  # noqa: E402
from vshp_ros.orchestrator import RunRequest, run  # noqa: E402
from vshp_ros.transport.rclpy_adapter import convert  # noqa: E402
from vshp_ros.transport.rclpy_adapter.node import VshpNode, autostart, qos_profile  # noqa: E402

TYPES = [m.CLOCK, *m.msg_definitions()]


@pytest.mark.parametrize("typename", TYPES)
def test_our_cdr_is_rclpys_cdr_and_the_field_copy_agrees(typename):
    msg = sample(typename, t=7.5)
    ros_cls = convert.ros_class(typename)
    ros = convert.to_ros(msg)
    assert isinstance(ros, ros_cls)
    assert bytes(serialize_message(ros)) == m.serialize(msg)
    decoded = deserialize_message(m.serialize(msg), ros_cls)
    assert m.serialize(convert.from_ros(decoded, typename)) == m.serialize(msg)


def test_qos_profiles_are_those_of_design_section_5():
    data, clock, latched = qos_profile("data"), qos_profile("clock"), qos_profile("latched")
    assert (data.reliability, data.durability, data.depth) == (ReliabilityPolicy.RELIABLE,
                                                               DurabilityPolicy.VOLATILE, 10)
    assert (clock.reliability, clock.depth) == (ReliabilityPolicy.BEST_EFFORT, 1)
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL


@pytest.fixture
def params_file(tmp_path):
    path = tmp_path / "params.yaml"
    Config.load().dump(path)
    return path


def test_plant_alone_runs_its_ticks_on_rclpy(params_file):
    rclpy.init(args=["test", "--ros-args", "--params-file", str(params_file),
                     "-p", "runtime.scenario:=steady-open-loop", "-p", "runtime.duration_s:=0.05"])
    nodes = []
    try:
        plant = VshpNode("plant_simulator")
        autostart(plant)  # configure, activate: what main() does with runtime.autostart
        listener = rclpy.create_node("vshp_test_listener")
        nodes += [plant, listener]
        got: list = []
        clocks: list = []  # (stamp in ns, measurements received by then)
        listener.create_subscription(convert.ros_class(m.PLANT_MEASUREMENT), topics.MEASUREMENT, got.append,
                                     qos_profile("data", 100))
        listener.create_subscription(convert.ros_class(m.CLOCK), topics.CLOCK,
                                     lambda c: clocks.append((c.clock.sec * 10**9 + c.clock.nanosec, len(got))),
                                     qos_profile("clock"))
        assert (plant.get_name(), plant.get_namespace()) == ("plant_simulator", "/vshp")  # its topics: /vshp/...
        assert plant.get_parameter("plant.waterway.c_s_s").value == 25.0
        assert plant.get_parameter("period_s").value == 0.01
        executor = SingleThreadedExecutor()
        executor.add_node(plant)
        executor.add_node(listener)
        executor.spin_until_future_complete(plant.finished, timeout_sec=20.0)
        assert plant.finished.done() and plant.error is None
        end = time.monotonic() + 5.0
        while len(got) < 6 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert plant.stepper.stats.steps == 6
        assert [msg.header.stamp.nanosec for msg in got] == [k * 10_000_000 for k in range(6)]
        assert all(0.9 < msg.omega < 1.1 for msg in got)
        (info,) = listener.get_publishers_info_by_topic(topics.MEASUREMENT)
        assert info.node_name == "plant_simulator"
        assert info.topic_type == m.PLANT_MEASUREMENT
        assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        (clock_info,) = listener.get_publishers_info_by_topic(topics.CLOCK)
        assert clock_info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        # the time master publishes a started clock (non-zero: rclcpp counts 0 as not started)
        # while the graph forms, before its first tick, so `ros2 bag record --use-sim-time`
        # subscribes and the plant's wait for the recorder ends (issue 9, item 2)
        assert clocks and clocks[0] == (1, 0)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


def test_a_realtime_node_catches_up_the_ticks_whose_clock_it_missed(params_file):
    """issue 16 item 8: /clock keeps only its newest sample, so a node busy or descheduled
    for a tick sees a later one next. It steps every due tick between, in order, each with the
    inputs up to its own tick (none skipped, each a missed deadline); a gap longer than
    CATCH_UP_S (a stalled process) is skipped, and counted."""
    from vshp_ros.transport.rclpy_adapter.node import CATCH_UP_S

    rclpy.init(args=["test", "--ros-args", "--params-file", str(params_file), "-p", "runtime.clock:=realtime",
                     "-p", "runtime.scenario:=load-step-1pct", "-p", "runtime.duration_s:=1.0"])
    try:
        pll = VshpNode("pll_estimator")
        autostart(pll)
        assert pll.phase == "running"
        stepped: list[tuple[int, list[int]]] = []  # (tick, stamps of the measurements it received)
        received: list[int] = []
        receive, step = pll.core.receive, pll.stepper.step

        def spy_receive(topic, msg):
            if topic == topics.MEASUREMENT:
                received.append(m.stamp_ns(msg))
            receive(topic, msg)

        def spy_step(t, catch_up=False):
            k, out = step(t, catch_up)
            stepped.append((k, received[:]))
            received.clear()
            return k, out

        pll.core.receive, pll.stepper.step = spy_receive, spy_step

        def clock(k):
            pll._on_clock(m.serialize(m.clock(k * 0.01)))

        def measurement(k):
            pll.stepper.offer(topics.MEASUREMENT, m.serialize(m.make(m.PLANT_MEASUREMENT, k * 0.01, omega=1.0)))

        measurement(0)
        clock(0)
        for k in range(1, 6):
            measurement(k)
        clock(5)  # the /clock of ticks 1-4 never seen
        assert [k for k, _ in stepped] == [0, 1, 2, 3, 4, 5]
        assert [got for _, got in stepped] == [[k * 10_000_000] for k in range(6)]  # each its own tick's
        stats = pll.stepper.stats
        assert (stats.caught_up_ticks, stats.skipped_ticks) == (4, 0) and stats.missed_deadlines >= 4
        stepped.clear()
        back = round(CATCH_UP_S / 0.01)
        clock(40)  # a stall: 34 due ticks missed, only the newest `back` of them caught up
        assert [k for k, _ in stepped] == list(range(40 - back, 41))
        assert (stats.caught_up_ticks, stats.skipped_ticks) == (4 + back, 34 - back)
        assert pll.diagnostics()["skipped_ticks"] == 34 - back
        pll.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_parameters_are_declared_with_descriptors_from_the_settings(params_file):
    rclpy.init(args=["test", "--ros-args", "--params-file", str(params_file)])
    try:
        plant = VshpNode("plant_simulator")
        (c_s,) = plant.describe_parameters(["plant.waterway.c_s_s"])
        assert "surge tank" in c_s.description
        assert "unit: s" in c_s.additional_constraints and "range: (0, 1000]" in c_s.additional_constraints
        assert c_s.floating_point_range[0].from_value == 0.0
        (seed,) = plant.describe_parameters(["noise.seed"])
        assert seed.integer_range[0].from_value == 0
        (clock,) = plant.describe_parameters(["runtime.clock"])
        assert "one of: sync, realtime" in clock.additional_constraints
        assert plant.get_parameter("use_sim_time").value is False
        plant.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_a_live_parameter_is_validated_and_applied_from_the_next_step(params_file):
    rclpy.init(args=["test", "--ros-args", "--params-file", str(params_file), "-p", "runtime.scenario:=gen-trip-pid"])
    try:
        gov = VshpNode("pid_governor")
        # unconfigured (a lifecycle node): the set-time rules hold already
        assert not gov.set_parameters([Parameter("g_ref_min", value=1.5)])[0].successful
        assert gov.trigger_configure() == TransitionCallbackReturn.SUCCESS
        ok = gov.set_parameters([Parameter("rate_max_per_s", value=0.1)])[0]
        assert ok.successful and gov.get_parameter("rate_max_per_s").value == 0.1
        assert gov.core.governor.rate_max == 0.2  # not within a step: from the next one
        gov.core.tick(0.0)
        assert gov.core.governor.rate_max == 0.1 and gov.core.own.rate_max_per_s == 0.1
        bad = gov.set_parameters([Parameter("g_ref_min", value=1.5)])[0]  # the settings' cross-field check
        assert not bad.successful and "must be below g_ref_max" in bad.reason
        assert gov.get_parameter("g_ref_min").value == 0.1 and gov.core.governor.g_min == 0.1
        assert not gov.set_parameters([Parameter("k_p", value=-1.0)])[0].successful  # out of range
        assert not gov.set_parameters([Parameter("k_p", value="abc")])[0].successful  # fixed type
        assert "read-only" in gov.set_parameters([Parameter("period_s", value=0.5)])[0].reason
        gov.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_each_node_declares_its_own_parameters_and_refuses_shared_changes(params_file):
    rclpy.init(args=["test", "--ros-args", "--params-file", str(params_file), "-r", "__ns:=/unit2"])
    try:
        vsg = VshpNode("vsg_controller")
        names = set(vsg.get_parameters_by_prefix("").keys())
        assert {"vsg.droop", "period_s", "plant.converter.p_max", "runtime.clock"} <= names
        assert not any(n.startswith(("grid.", "tso.", "plant.waterway.", "noise.")) for n in names)
        for _ in range(2):  # refused before configure (lifecycle: unconfigured) and after
            result = vsg.set_parameters([Parameter("vsg.droop", value=0.04)])[0]
            assert not result.successful and "MPC's prediction model" in result.reason
            assert vsg.get_parameter("vsg.droop").value == 0.01
            if vsg.phase == "unconfigured":
                assert vsg.trigger_configure() == TransitionCallbackReturn.SUCCESS
        (droop,) = vsg.describe_parameters(["vsg.droop"])
        assert not droop.dynamic_typing and "not changed live" in droop.additional_constraints
        # `__ns` moves the node and its (relative) topics: the dds backend's --namespace /unit2
        assert vsg.get_namespace() == "/unit2"
        # (the graph names the node's own publishers asynchronously: asked until it does, 10 s at most)
        wanted, end = topics.topic_name(topics.VSG_COMMAND, "/unit2"), time.monotonic() + 10.0
        while True:
            published = {name for name, _ in vsg.get_publisher_names_and_types_by_node("vsg_controller", "/unit2")}
            if wanted in published or time.monotonic() > end:
                break
            time.sleep(0.05)
        assert wanted in published, published
        vsg.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_an_out_of_range_parameter_fails_naming_it(params_file):
    rclpy.init(args=["test", "--ros-args", "--params-file", str(params_file), "-p", "plant.waterway.c_s_s:=-1.0"])
    try:
        with pytest.raises(ConfigError, match=r"plant\.waterway\.c_s_s"):
            VshpNode("plant_simulator")
    finally:
        rclpy.try_shutdown()


def _table(path):
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return rows


def test_vshp_run_on_rclpy_with_the_sync_clock_equals_the_inproc_run(tmp_path):
    common = dict(scenario="load-step-1pct", duration_s=2.0, plots=False)
    run(RunRequest(out=tmp_path / "inproc", backend="inproc", **common))
    result = run(RunRequest(out=tmp_path / "rclpy", backend="rclpy", clock="sync", **common))
    a, b = _table(tmp_path / "inproc" / "timeseries.csv"), _table(tmp_path / "rclpy" / "timeseries.csv")
    assert len(a) == len(b) == 201
    skip = {"mpc_solve_ms"}  # wall-clock timing
    for ra, rb in zip(a, b, strict=True):
        for col in ra:
            if col in skip:
                continue
            try:
                assert abs(float(ra[col]) - float(rb[col])) <= 1e-9, col
            except ValueError:
                assert ra[col] == rb[col], col
    assert (tmp_path / "rclpy" / "bag" / "metadata.yaml").exists()
    transport = result.metrics["transport"]
    assert transport["backend"] == "rclpy"
    # the same metrics.json schema as the inproc run (and the dds one: test_metrics_schema.py)
    from test_metrics_schema import assert_same_schema

    inproc = json.loads((tmp_path / "inproc" / "metrics.json").read_text())
    assert_same_schema(inproc, json.loads((tmp_path / "rclpy" / "metrics.json").read_text()))
    assert sum(transport["sync_timeouts"].values()) == 0


def test_vshp_run_on_rclpy_in_a_namespace_moves_every_topic(tmp_path):
    common = dict(scenario="load-step-1pct", duration_s=1.0, plots=False)
    run(RunRequest(out=tmp_path / "inproc", backend="inproc", **common))
    run(RunRequest(out=tmp_path / "rclpy", backend="rclpy", clock="sync", namespace="unit3", **common))
    a, b = _table(tmp_path / "inproc" / "timeseries.csv"), _table(tmp_path / "rclpy" / "timeseries.csv")
    assert len(a) == len(b) == 101
    assert [r["omega"] for r in a] == [r["omega"] for r in b]
    from vshp_ros.bag import message_counts

    counts = message_counts(tmp_path / "rclpy" / "bag")
    assert counts["/unit3/plant/measurement"] == 101  # the names on the wire, as the dds backend's
    assert not any(t.startswith("/vshp/") for t in counts), counts
