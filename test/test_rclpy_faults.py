"""The rclpy counterparts of test_dds_faults' input checks (skipped where rclpy or vshp_msgs is
missing; run in the ROS job, .ci/run): an rclpy node applies the binding core's rules
(transport/binding.py) to what arrives on its subscriptions, counted by reason (Node.reject)
as on dds: future, stale, out-of-order, undecodable and NaN messages change nothing.

Foreign writers: rclpy hands a subscription no writer identity per message, so a node of a
launched run (a run id) takes its writers' run from the graph (rclpy_adapter/trust.py: the
producer's node name and the run's enclave); a node without a run id trusts its domain.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("vshp_msgs")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from vshp_ros import messages as m  # noqa: E402
from vshp_ros.config import Config, resolve  # noqa: E402
from vshp_ros.nodes import base as topics  # noqa: E402
from vshp_ros.transport.rclpy_adapter import convert  # noqa: E402
from vshp_ros.transport.rclpy_adapter.node import VshpNode, autostart, qos_profile  # noqa: E402
from vshp_ros.transport.rclpy_adapter.trust import run_enclave  # noqa: E402
from vshp_ros.transport.spec import build_spec  # noqa: E402

TICK = 0.01


@pytest.fixture
def vsg(tmp_path):
    params = tmp_path / "params.yaml"
    Config.load().dump(params)
    rclpy.init(args=["test", "--ros-args", "--params-file", str(params),
                     "-p", "runtime.scenario:=load-step-1pct", "-p", "runtime.duration_s:=2.0"])
    node = VshpNode("vsg_controller")
    autostart(node)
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


FEEDER = Path(__file__).resolve().parent / "rclpy_feeder.py"
RUN_ID = "a1b2c3d4e5f6"


def _feed(executor, name: str, enclave: str, stamps: list[float]) -> None:
    """Publish FrequencyEstimates from process `name` in `enclave`, spinning the node meanwhile."""
    proc = subprocess.Popen([sys.executable, str(FEEDER), name, topics.FREQUENCY, m.FREQUENCY_ESTIMATE,
                             *map(str, stamps), "--ros-args", "--enclave", enclave])
    try:
        assert _spin_until(executor, lambda: proc.poll() is not None, timeout_s=90.0)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0


def test_an_rclpy_node_of_a_run_rejects_the_writers_of_another_run(tmp_path):
    spec = build_spec("load-step-1pct", *resolve("load-step-1pct", {}), duration_s=2.0, run_id=RUN_ID)
    spec.write(tmp_path / "run.json")
    rclpy.init(args=["test", "--ros-args", "-p", f"runtime.spec:={tmp_path / 'run.json'}"])
    node = VshpNode("vsg_controller")
    autostart(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        stats = node.core.stats[topics.FREQUENCY]
        # the frequency's producer by name, but in another run's enclave: every message foreign
        _feed(executor, "pll_estimator", run_enclave("0ther0run000"), [0.0, 0.0, 0.0])
        assert _spin_until(executor, lambda: stats.by_reason.get("foreign") == 3)
        # this run's enclave, but not a producer of the topic in the run's schedule
        _feed(executor, "vshp_intruder", run_enclave(RUN_ID), [0.0])
        assert _spin_until(executor, lambda: stats.by_reason.get("foreign") == 4)
        assert not node.stepper.buffer[topics.FREQUENCY]  # nothing of them was queued
        report = node.diagnostics()
        assert report["foreign"] == {topics.FREQUENCY: 4}
        assert report["foreign_writers"][topics.FREQUENCY]["/vshp/pll_estimator (enclave /vshp_run/r0ther0run000)"] \
            == "0ther0run000"
        assert report["foreign_writers"][topics.FREQUENCY]["/vshp/vshp_intruder (no producer of "
                                                           f"{topics.FREQUENCY} in this run)"] is None
        assert report["run_id"] == RUN_ID
        # the producer in the run's enclave: taken and queued
        _feed(executor, "pll_estimator", run_enclave(RUN_ID), [0.0])
        assert _spin_until(executor, lambda: len(node.stepper.buffer[topics.FREQUENCY]) == 1
                           or node.stepper.stats.steps > 0)
        assert stats.by_reason == {"foreign": 4}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
