"""The binding core (transport/binding.py): the rules every transport applies between the wire
and a node, checked here without any middleware; test_dds_faults and test_rclpy_faults check
that each transport really goes through them."""

from __future__ import annotations

import math
import time

import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.nodes import base as topics
from vshp_ros.transport.binding import Inputs, RealtimeClock, SyncClock
from vshp_ros.transport.rclpy_adapter.sync import RealtimeStepper, SyncStepper
from vshp_ros.transport.spec import build_spec

TICK = 0.01


@pytest.fixture
def run():
    scenario, cfg = resolve("load-step-1pct")
    spec = build_spec("load-step-1pct", scenario, cfg, run_id="run001")
    return spec


def freq(t: float, **kw) -> bytes:
    return m.serialize(m.make(m.FREQUENCY_ESTIMATE, t, **kw))


def reasons(node, topic=topics.FREQUENCY) -> dict[str, int]:
    return dict(node.stats[topic].by_reason)


def test_each_rule_rejects_for_its_reason_and_the_rest_is_delivered_in_stamp_order(run):
    vsg = run.create_node("vsg_controller")
    clock = SyncClock(TICK)
    inputs = Inputs(vsg, run.schedule, clock)
    box = inputs.inboxes[topics.FREQUENCY]
    assert inputs.offer(box, freq(0.01), "run001")
    assert inputs.offer(box, freq(0.0), "run001")  # late, but queued before the newer one
    assert not inputs.offer(box, freq(0.0), "other-run")  # foreign
    assert not inputs.offer(box, freq(0.0), None)  # a writer that announces no run: foreign too
    assert not inputs.offer(box, b"\x00\x01\x00\x00garbage", "run001")  # undecodable
    assert not inputs.offer(box, freq(5.0), "run001")  # far ahead of tick 0: future
    assert reasons(vsg) == {"foreign": 2, "invalid": 1, "future": 1}
    assert [s for s, _ in box.buffer] == [0, 10_000_000]
    inputs.deliver(0)  # tick 0: the frequency estimator comes before the VSG, so <= t_0
    assert vsg.newest(topics.FREQUENCY).header.stamp.nanosec == 0 and len(box.buffer) == 1
    inputs.deliver(1)
    assert vsg.newest(topics.FREQUENCY).header.stamp.nanosec == 10_000_000
    # a NaN, and a message older than one accepted: the node's own rules, after delivery
    clock.at(2)
    assert inputs.offer(box, freq(0.02, delta_f=math.nan), "run001")
    assert inputs.offer(box, freq(0.005), "run001")
    inputs.deliver(2)
    assert reasons(vsg) == {"foreign": 2, "invalid": 2, "future": 1, "out_of_order": 1}
    # far behind the node's tick: stale (VSG: 50 periods of 10 ms)
    clock.at(200)
    assert not inputs.offer(box, freq(0.03), "run001")
    assert reasons(vsg)["stale"] == 1
    rep = inputs.report()
    assert rep["foreign"] == {topics.FREQUENCY: 2} and rep["rejected"][topics.FREQUENCY] == 7
    assert rep["rejected_by_reason"][topics.FREQUENCY] == reasons(vsg)


def test_a_node_outside_a_launched_run_trusts_its_domain(run):
    lone = run.with_identity(run_id="")
    vsg = lone.create_node("vsg_controller")
    inputs = Inputs(vsg, lone.schedule, SyncClock(TICK))
    assert inputs.offer(inputs.inboxes[topics.FREQUENCY], freq(0.0), None)
    assert inputs.offer(inputs.inboxes[topics.FREQUENCY], freq(0.0), "any-run")


def test_the_realtime_clock_checks_stamps_against_its_source(run):
    vsg = run.create_node("vsg_controller")
    now = [0]
    inputs = Inputs(vsg, run.schedule, RealtimeClock(TICK, source=lambda: now[0]))
    box = inputs.inboxes[topics.FREQUENCY]
    assert inputs.offer(box, freq(0.05), "run001")  # within the latency margin of /clock
    assert not inputs.offer(box, freq(30.0), "run001")  # far ahead: future
    now[0] = 10 * 10**9
    assert not inputs.offer(box, freq(1.0), "run001")  # far behind: stale
    assert reasons(vsg) == {"future": 1, "stale": 1}


def test_the_rclpy_steppers_go_through_the_same_core(run):
    """rclpy_adapter/sync.py offers raw CDR to the core: the same reasons as above."""
    vsg = run.create_node("vsg_controller")
    stepper = SyncStepper(vsg, run.schedule, 10, timeout_s=1.0, clock=lambda: 0.0)
    assert not stepper.offer(topics.FREQUENCY, freq(7.0))
    assert not stepper.offer(topics.FREQUENCY, b"\x00\x01\x00\x00junk")
    assert stepper.offer(topics.FREQUENCY, freq(0.0))
    assert reasons(vsg) == {"future": 1, "invalid": 1}
    assert stepper.missing(0) == [topics.SETPOINTS]  # a rejected message is not "arrived"
    plant = run.create_node("plant_simulator")
    rt = RealtimeStepper(plant, run.schedule, source=lambda: 0)
    assert not rt.offer(topics.SETPOINTS, m.serialize(m.make(m.SETPOINTS, 40.0, p_g_ref=0.8, g_ref=0.8)))
    assert reasons(plant, topics.SETPOINTS) == {"future": 1}


def test_by_hand_a_late_first_message_does_not_leave_the_input_stale_for_good(run, monkeypatch):
    """A node started by hand learns each producer's clock offset from its first message; one
    that came 0.5 s late (a partition, a loaded machine) made every later sample 'future' for
    the rest of the run (issue 14 item 6). After the staleness window of such samples the
    offset is learnt again and the input is fresh."""
    from vshp_ros.transport import binding

    vsg = run.create_node("vsg_controller")
    clock = RealtimeClock(TICK, common_start=False)
    mono = [100.0]
    monkeypatch.setattr(binding.time, "monotonic", lambda: mono[0])
    clock.start(100.0, 1.0)
    inputs = Inputs(vsg, run.schedule, clock)
    warned = []
    inputs.on_warning = warned.append
    box = inputs.inboxes[topics.FREQUENCY]
    mono[0] = 100.5
    assert inputs.offer(box, freq(0.0), "run001")  # stamped 0, taken 0.5 s late: the offset
    admitted = []
    for i in range(1, 101):  # then every 10 ms on time
        mono[0] = 100.5 + i * TICK
        admitted.append(inputs.offer(box, freq(0.5 + i * TICK), "run001"))
    window_s = vsg.stale_after_s + binding.REALTIME_LATENCY_MARGIN_S
    first = admitted.index(True)
    assert not any(admitted[:first]) and all(admitted[first:])
    assert window_s - 2 * TICK <= first * TICK <= window_s + 2 * TICK
    assert reasons(vsg) == {"future": first}
    assert inputs.report()["clock_offset_relearnt"] == {topics.FREQUENCY: 1}
    assert any("offset learnt again" in w for w in warned)
    # a spoofer's single sample far ahead does not move the offset: refused as future
    assert not inputs.offer(box, freq(30.0), "run001")
    assert inputs.offer(box, freq(0.5 + 101 * TICK), "run001")


def test_without_a_common_start_the_staleness_check_applies_the_producers_offset(run):
    """A realtime node started on its own clock, 3 s after its producer (issue 15): the
    producer's stamps are 3 s ahead of the node's time, and the first message sets that
    offset; later messages are admitted and not stale at the node's step, as with one start."""
    vsg = run.create_node("vsg_controller")
    clock = RealtimeClock(TICK, common_start=False)
    clock.start(time.monotonic() - 10.0, 1.0)  # the node is 10 s into its run
    inputs = Inputs(vsg, run.schedule, clock)
    box = inputs.inboxes[topics.FREQUENCY]
    now = clock.now_ns() * 1e-9
    assert inputs.offer(box, freq(now - 3.0), "run001")  # behind by 3 s: the producer started later
    assert inputs.offer(box, freq(now - 2.99), "run001")
    inputs.deliver(None)
    assert vsg.stamp_offsets_ns[topics.FREQUENCY] < -2.9e9
    vsg.tick(now)
    assert topics.FREQUENCY not in vsg.stale and vsg.stats[topics.FREQUENCY].stale_steps == 0
    vsg.stamp_offsets_ns.clear()  # without the offset the same input is 3 s old: stale
    vsg.tick(now)
    assert topics.FREQUENCY in vsg.stale
