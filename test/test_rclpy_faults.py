"""The rclpy counterparts of test_dds_faults' input checks (skipped where rclpy or vshp_msgs is
missing; run in the ROS job, .ci/run): an rclpy node applies the binding core's rules
(transport/binding.py) to what arrives on its subscriptions, counted by reason (Node.reject)
as on dds: future, stale, out-of-order, undecodable and NaN messages change nothing.

Foreign writers: rclpy hands a subscription no writer identity (no USER_DATA, no publisher
GID per message), so an rclpy node trusts its domain and namespace, as every ROS 2 node does;
per-run isolation is the dds transport's (test_dds_faults, test_input_trust).
"""

from __future__ import annotations

import math
import time

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("vshp_msgs")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from vshp_ros import messages as m  # noqa: E402
from vshp_ros.config import Config  # noqa: E402
from vshp_ros.nodes import base as topics  # noqa: E402
from vshp_ros.transport.rclpy_adapter import convert  # noqa: E402
from vshp_ros.transport.rclpy_adapter.node import VshpNode, qos_profile  # noqa: E402

TICK = 0.01


@pytest.fixture
def vsg(tmp_path):
    params = tmp_path / "params.yaml"
    Config.load().dump(params)
    rclpy.init(args=["test", "--ros-args", "--params-file", str(params),
                     "-p", "runtime.scenario:=load-step-1pct", "-p", "runtime.duration_s:=2.0"])
    node = VshpNode("vsg_controller")
    peer = rclpy.create_node("vshp_test_feeder")
    pubs = {t: peer.create_publisher(convert.ros_class(typ), t, qos_profile("data"))
            for t, typ in ((topics.FREQUENCY, m.FREQUENCY_ESTIMATE), (topics.SETPOINTS, m.SETPOINTS))}
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    executor.add_node(peer)
    deadline = time.monotonic() + 30
    while min(p.get_subscription_count() for p in pubs.values()) < 1 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    try:
        yield node, pubs, executor
    finally:
        node.destroy_node()
        peer.destroy_node()
        rclpy.try_shutdown()


def _spin_until(executor, done, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return done()


def test_an_rclpy_node_rejects_what_the_dds_nodes_reject(vsg):
    node, pubs, executor = vsg
    stats = node.core.stats[topics.FREQUENCY]

    def send(topic, t, raw=None, **kw):
        typ = m.FREQUENCY_ESTIMATE if topic == topics.FREQUENCY else m.SETPOINTS
        pubs[topic].publish(raw if raw is not None else m.serialize(m.make(typ, t, **kw)))

    # far in the future (tick 0 of a sync run): rejected before it is queued
    send(topics.FREQUENCY, 30.0)
    # undecodable bytes: rejected as invalid, never a crash
    send(topics.FREQUENCY, 0.0, raw=b"\x00\x01\x00\x00not a message")
    assert _spin_until(executor, lambda: stats.by_reason.get("future") == 1 and stats.by_reason.get("invalid") == 1)
    # step the node to tick 99: setpoints of their producer's due ticks (the local governor's,
    # every 20 ms, beside the MPC), the frequency of every tick
    period = max(p.period_ticks for p in node.schedule.producers(topics.SETPOINTS))
    for k in range(100):
        if k % period == 0:
            send(topics.SETPOINTS, k * TICK, p_g_ref=0.8, g_ref=0.8)
        send(topics.FREQUENCY, k * TICK)
        assert _spin_until(executor, lambda k=k: node.stepper.next_tick is not None and node.stepper.next_tick > k)
    assert node.stepper.stats.steps == 100
    # a NaN and an older-than-accepted message reach the node and are rejected there
    send(topics.FREQUENCY, 1.0, delta_f=math.nan)
    send(topics.FREQUENCY, 0.9)
    send(topics.FREQUENCY, 1.0)
    assert _spin_until(executor, lambda: len(node.stepper.buffer[topics.FREQUENCY]) == 3)
    send(topics.SETPOINTS, 1.0, p_g_ref=0.8, g_ref=0.8)
    assert _spin_until(executor, lambda: node.stepper.stats.steps == 101)
    # far behind the node's tick (its staleness window is 0.5 s): stale, before it is queued
    send(topics.FREQUENCY, 0.2)
    assert _spin_until(executor, lambda: stats.by_reason.get("stale") == 1)
    assert stats.by_reason == {"future": 1, "invalid": 2, "out_of_order": 1, "stale": 1}
    assert stats.rejected == 5
    assert m.stamp_ns(node.core.newest(topics.FREQUENCY)) == 10**9  # the good 1.0 s message is in use
    assert node.core.newest(topics.FREQUENCY).delta_f == 0.0
    diag = node.diagnostics()["inputs"][topics.FREQUENCY]["rejected_by_reason"]
    assert diag == stats.by_reason
