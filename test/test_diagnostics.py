"""/diagnostics (issue 16 item 2): each node's DiagnosticArray built from its report by
transport/diagnostics.py, the same for dds and rclpy: standard levels (OK, WARN, ERROR,
STALE), WARN for what is new since the last array, the bytes ROS 2 sends, and the summary
`vshp bag-info` and `vshp results` print."""

from __future__ import annotations

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.nodes.base import FREQUENCY, SETPOINTS
from vshp_ros.nodes.registry import create_node
from vshp_ros.transport import diagnostics as d
from vshp_ros.transport.dds.idl import serialize_idl


def _node(name: str):
    scenario, cfg = resolve("load-step-1pct")
    return create_node(name, cfg, scenario)


def _levels(reporter, node, report=None):
    report = {"diagnostics": node.diagnostics(), **(report or {})}
    return {s.name.split(": ")[1]: s for s in reporter.statuses(report, node.step_times_ms, node.stale)}


def test_a_fresh_node_is_ok_in_every_part():
    node = _node("vsg_controller")
    got = _levels(d.Reporter(node.name), node)
    assert set(got) == {"inputs", "timing", "vsg"}
    assert all(s.level == d.OK for s in got.values())


def test_rejections_warn_by_reason_once_then_ok_again():
    node = _node("vsg_controller")
    rep = d.Reporter(node.name)
    _levels(rep, node)
    node.reject(FREQUENCY, "future", "a test")
    node.reject(FREQUENCY, "foreign", "a test")
    got = _levels(rep, node)["inputs"]
    assert got.level == d.WARN and got.message.startswith("2 rejected, 0 stale steps")
    values = dict(got.values)
    assert values[f"{FREQUENCY} rejected future"] == "1" and values[f"{FREQUENCY} rejected foreign"] == "1"
    assert _levels(rep, node)["inputs"].level == d.OK  # nothing new since


def test_a_stale_input_is_stale_level():
    node = _node("vsg_controller")
    node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.0, delta_f=0.0, rocof=0.0))
    node.receive(SETPOINTS, m.make(m.SETPOINTS, 0.0, p_g_ref=0.8, g_ref=0.76, source="mpc"))
    node.tick(0.0)
    assert _levels(d.Reporter(node.name), node)["inputs"].level == d.OK
    rep = d.Reporter(node.name)
    node.tick(5.0)  # both inputs 5 s old, beyond stale_after_s
    got = _levels(rep, node)["inputs"]
    assert got.level == d.STALE and FREQUENCY in got.message
    for t in (5.0, 5.7):
        node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, t, delta_f=0.0, rocof=0.0))
        node.receive(SETPOINTS, m.make(m.SETPOINTS, t, p_g_ref=0.8, g_ref=0.76, source="mpc"))
        node.tick(t + 0.05)  # fresh again
        if t == 5.0:
            assert _levels(rep, node)["inputs"].level == d.OK
            node.tick(5.7)  # stale for a step between two arrays: counted
    got = _levels(rep, node)["inputs"]
    assert got.level == d.WARN and "2 stale steps" in got.message


def test_missed_deadlines_warn_with_their_causes_and_the_step_time_p99():
    node = _node("pll_estimator")
    for ms in range(1, 101):
        node.step_times_ms.append(float(ms))
    rep = d.Reporter(node.name)
    rt = {"clock": "realtime", "steps": 100,
          "realtime": {"missed_deadlines": 3, "skipped_ticks": 1, "miss_causes": {"late_wakeup": 2, "preempted": 1}}}
    got = _levels(rep, node, rt)["timing"]
    values = dict(got.values)
    assert got.level == d.WARN and values["missed_deadlines"] == "3" and values["skipped_ticks"] == "1"
    assert values["missed late_wakeup"] == "2" and values["missed preempted"] == "1"
    assert values["step_time_p99_ms"] == "99"
    assert _levels(rep, node, rt)["timing"].level == d.OK


def test_the_mpc_reports_status_slack_and_solve_time_and_errors_on_failed_solves():
    node = _node("mpc_controller")
    rep = d.Reporter(node.name)
    mpc = _levels(rep, node)["mpc"]
    assert mpc.level == d.OK and {"status", "slack_steps", "solve_time_p99_ms"} <= dict(mpc.values).keys()
    node.controller.counts["failures"] += 1
    assert _levels(rep, node)["mpc"].level == d.ERROR
    node.controller.counts["late"] += 1
    assert _levels(rep, node)["mpc"].level == d.WARN


def test_the_plant_reports_the_servo_guard_and_caught_up_ticks():
    node = _node("plant_simulator")
    rep = d.Reporter(node.name)
    assert _levels(rep, node)["plant"].level == d.OK
    node.caught_up_ticks += 4
    got = _levels(rep, node)["plant"]
    assert got.level == d.WARN and "4 caught-up ticks" in got.message
    assert dict(got.values)["caught_up_ticks"] == "4"


def test_the_governor_says_who_is_in_control():
    rep = d.Reporter("pid_governor")
    base = {"inputs": {}, "rate_limited_steps": 0, "range_limited_steps": 0}
    mpc = rep.statuses({"diagnostics": {**base, "fallback": {"in_control_at_end": "mpc", "transfers": 0}}})[2]
    assert mpc.level == d.OK and mpc.message == "in control: mpc"
    fb = rep.statuses({"diagnostics": {**base, "fallback": {"in_control_at_end": "fallback", "transfers": 1}}})[2]
    assert fb.level == d.WARN and fb.message == "in control: fallback"
    alone = rep.statuses({"diagnostics": base})[2]
    assert alone.message == "in control: pid_governor"


def test_the_array_is_the_ros2_wire_type_and_reads_back():
    node = _node("vsg_controller")
    msg = d.Reporter(node.name, hardware_id="host1").message(2.5, {"diagnostics": node.diagnostics()}, node)
    assert msg.__msgtype__ == "diagnostic_msgs/msg/DiagnosticArray"
    data = m.serialize(msg)
    assert serialize_idl(msg) == data.ljust((len(data) + 3) & ~3, b"\0")  # what a ROS 2 peer decodes
    back = m.deserialize(data, d.TYPE)
    assert m.stamp_ns(back) == 2_500_000_000
    assert [s.name for s in back.status] == ["vsg_controller: inputs", "vsg_controller: timing", "vsg_controller: vsg"]
    assert all(s.hardware_id == "host1" and s.values for s in back.status)


def test_the_final_arrays_are_stamped_at_each_nodes_last_tick_and_name_their_node():
    from vshp_ros.transport.spec import schedule_of

    scenario, cfg = resolve("load-step-1pct")
    final = d.final_stamps_ns(schedule_of(cfg, scenario, 0.01), 301)
    assert final["plant_simulator"] == 3_010_000_000  # every tick
    assert final["mpc_controller"] == 3_000_000_000  # every 20 ticks: its last is tick 300
    assert final["kalman_filter"] == 3_000_000_000  # every 2 ticks
    node = _node("mpc_controller")
    assert d.node_of(d.Reporter(node.name).message(3.0, {"diagnostics": node.diagnostics()}, node)) == node.name
    assert d.node_of(m.msg_class(d.TYPE)(header=m.header(0.0), status=[])) is None


def test_summary_keeps_the_worst_and_last_level_per_status():
    node = _node("vsg_controller")
    rep = d.Reporter(node.name)
    arrays = [rep.message(0.0, {"diagnostics": node.diagnostics()}, node)]
    node.reject(FREQUENCY, "stale", "a test")
    arrays.append(rep.message(1.0, {"diagnostics": node.diagnostics()}, node))
    arrays.append(rep.message(2.0, {"diagnostics": node.diagnostics()}, node))
    s = d.summarize(arrays)["vsg_controller: inputs"]
    assert s["arrays"] == 3 and s["worst"] == "WARN" and s["last"] == "OK" and s["levels"] == {"OK": 2, "WARN": 1}
    lines = d.summary_lines(d.summarize(arrays))
    assert len(lines) == 3 and "worst WARN" in lines[0] and "WARN 1" in lines[0]


def test_arrays_are_due_once_a_period():
    p = d.Periodic(1.0)
    assert [p.due(t) for t in (0.0, 0.5, 0.99, 1.0, 1.5, 2.1)] == [True, False, False, True, False, True]


def test_the_step_time_p99_is_of_the_newest_steps_across_the_window_wrap():
    from vshp_ros.stats import Samples

    s = Samples(capacity=300)
    for ms in [1000.0] * 250 + [1.0] * 200:  # the slow steps are older than the newest 200
        s.append(ms)
    assert s.newest(3).tolist() == [1.0, 1.0, 1.0] and len(s.newest(1000)) == 300
    timing = d.Reporter("x").statuses({"clock": "realtime"}, s)[1]
    assert dict(timing.values)["step_time_p99_ms"] == "1"
