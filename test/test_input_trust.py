"""The transport-neutral input rules (nodes/base.py, transport/schedule.py): stamp checks,
out-of-order messages, rejection counts per reason, namespaced topic names, the run-id trust
rule and its round trip through schedule.json. The DDS behaviour is in test_dds_faults."""

from __future__ import annotations

import pytest

from vshp_ros import messages as m
from vshp_ros.nodes import base
from vshp_ros.nodes.base import Node, Port
from vshp_ros.transport.schedule import Schedule, run_of_user_data, run_user_data, trusted_writer


class Sink(Node):
    name = "sink"
    inputs = (Port(base.SETPOINTS, m.SETPOINTS, limits={"g_ref": (0.0, 2.0)}),)
    stale_after_s = 0.1

    def step(self, t, inputs):
        return {}


def sp(t: float, g: float = 0.5):
    return m.make(m.SETPOINTS, t, p_g_ref=0.8, g_ref=g, source="mpc")


def test_stamp_problem_future_and_stale():
    tick = 10_000_000
    assert base.stamp_problem(5 * tick, 5 * tick, tick, 10 * tick) is None
    assert base.stamp_problem(6 * tick, 5 * tick, tick, 10 * tick) is None  # one tick ahead: fine
    assert base.stamp_problem(6 * tick + 1, 5 * tick, tick, 10 * tick) == "future"
    assert base.stamp_problem(0, 20 * tick, tick, 10 * tick) == "stale"
    assert base.stamp_problem(0, 20 * tick, tick, None) is None  # no window: never stale


def test_an_old_message_never_replaces_a_newer_one_and_rejections_count_per_reason():
    node = Sink()
    assert node.receive(base.SETPOINTS, sp(1.0, 0.6))
    assert not node.receive(base.SETPOINTS, sp(0.0, 0.9))  # t = 0 after t = 1
    assert not node.receive(base.SETPOINTS, sp(1.0, 5.0))  # outside the limits
    assert node.newest(base.SETPOINTS).g_ref == 0.6
    assert not node.admit_stamp(base.SETPOINTS, 2_000_000_000_000, 1_000_000_000, 10_000_000, None)
    node.reject(base.SETPOINTS, "foreign", "test")
    inputs = node.diagnostics()["inputs"][base.SETPOINTS]
    assert inputs["rejected"] == 4 and inputs["received"] == 1
    assert inputs["rejected_by_reason"] == {"out_of_order": 1, "invalid": 1, "future": 1, "foreign": 1}
    with pytest.raises(ValueError, match="unknown rejection reason"):
        node.reject(base.SETPOINTS, "bored")


def test_topic_names_follow_the_namespace():
    assert base.topic_name(base.MEASUREMENT) == "/vshp/plant/measurement"
    assert base.topic_name(base.MEASUREMENT, "plant2") == "/plant2/plant/measurement"
    assert base.topic_name(base.MEASUREMENT, "/site/unit_2/") == "/site/unit_2/plant/measurement"
    assert base.topic_name(base.CLOCK, "plant2") == "/clock"  # /clock stays global (ROS convention)
    assert base.canonical_topic("/plant2/setpoints", "plant2") == base.SETPOINTS
    for bad in ("9plants", "a b", "/a//b", "ä"):
        with pytest.raises(ValueError, match="--namespace"):
            base.normalize_namespace(bad)


def test_the_trust_rule_reads_the_run_id_from_user_data():
    ud = f"typehash=RIHS01_00;{run_user_data('abc123')}".encode()
    assert run_of_user_data(ud) == "abc123" and trusted_writer(ud, "abc123")
    assert not trusted_writer(ud, "other")
    assert not trusted_writer(b"typehash=RIHS01_00;", "abc123")  # a ROS 2 tool announces no run
    # a node outside a launched run (started by hand: run id "") trusts its domain, as an
    # rclpy node does, so that it can run in a loop with rclpy nodes and ROS tools
    assert trusted_writer(b"typehash=RIHS01_00;", "") and trusted_writer(f"typehash=x;{run_user_data('')}", "")
    assert trusted_writer(ud, "")
    with pytest.raises(ValueError):
        run_user_data("a;b")


def test_schedule_carries_run_id_and_namespace(tmp_path):
    sched = Schedule.from_nodes([Sink()], 0.01, "feed00", "plant2")
    sched.write(tmp_path / "s.json")
    back = Schedule.read(tmp_path / "s.json")
    assert (back.run_id, back.namespace) == ("feed00", "/plant2")
    assert back.wire(base.SETPOINTS) == "/plant2/setpoints"
    old = Schedule.from_dict({"tick_s": 0.01, "nodes": []})  # a schedule.json from before
    assert (old.run_id, old.namespace) == ("", "/vshp")


def test_stale_counts_from_its_own_reference():
    tick = 10_000_000
    # a node that lags (at tick 10) while its inputs reach tick 500: an old-but-due message is fine
    assert base.stamp_problem(11 * tick, 500 * tick, tick, 5 * tick, stale_ref_ns=10 * tick) is None
    assert base.stamp_problem(2 * tick, 500 * tick, tick, 5 * tick, stale_ref_ns=10 * tick) == "stale"


def _metrics(lost=None, timeouts=0, foreign=0):
    return {"transport": {"recorder": {"lost": lost or {}}, "sync_timeouts": {"plant_simulator": timeouts},
                          "foreign": {"vsg_controller": foreign},
                          "rejected_by_reason": {"vsg_controller": {"foreign": foreign} if foreign else {}}}}


def test_the_checks_after_a_dds_run_fail_or_warn(capsys):
    from vshp_ros.config import Config
    from vshp_ros.settings.transport import SECTION, DdsTransportSettings
    from vshp_ros.transport.dds.launcher import LaunchError, _check

    restart = Config.load().node(SECTION, DdsTransportSettings).restart
    settings = DdsTransportSettings(sync_timeout_s=10.0, max_sync_timeouts=2, foreign_inputs="warn",
                                    recorder_flush_s=0.5, restart=restart)
    _check(_metrics(), settings, "sync")  # a clean run passes silently
    assert capsys.readouterr().err == ""
    with pytest.raises(LaunchError, match="lost 3 on /clock"):
        _check(_metrics(lost={"/clock": 3}), settings, "sync")
    _check(_metrics(lost={"/clock": 3}), settings, "realtime")  # realtime: a warning
    assert "lost 3 on /clock" in capsys.readouterr().err
    _check(_metrics(timeouts=2), settings, "sync")
    assert "2 sync timeout(s)" in capsys.readouterr().err
    with pytest.raises(LaunchError, match="max_sync_timeouts = 2"):
        _check(_metrics(timeouts=3), settings, "sync")
    _check(_metrics(foreign=5), settings, "sync")
    assert "outside this run" in capsys.readouterr().err
    strict = DdsTransportSettings(sync_timeout_s=10.0, max_sync_timeouts=0, foreign_inputs="fail",
                                  recorder_flush_s=0.5, restart=restart)
    with pytest.raises(LaunchError, match="foreign_inputs = fail"):
        _check(_metrics(foreign=5), strict, "sync")
