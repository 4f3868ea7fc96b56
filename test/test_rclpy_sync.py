"""The sync clock of the rclpy adapter (pure Python, no rclpy): nodes stepping on what they are
owed give exactly the in-process lockstep messages, whatever order messages arrive in."""

from __future__ import annotations

import dataclasses
import random
from collections import defaultdict, deque

import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.nodes import base as topics
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.transport.inproc import LockstepRuntime
from vshp_ros.transport.rclpy_adapter.sync import (
    RealtimeStepper,
    SyncStepper,
    final_ticks,
    limit,
    owed,
)
from vshp_ros.transport.schedule import Schedule

TICK = 0.01


def wire(msg) -> bytes:
    """The message's CDR bytes, with wall-clock timings (MPC solve and step times) zeroed."""
    if msg.__msgtype__ == m.MPC_DIAGNOSTICS:
        msg = dataclasses.replace(msg, solve_time_ms=0.0, step_time_ms=0.0)
    return m.serialize(msg)


def lockstep(scenario_name: str, n: int) -> dict[str, list[bytes]]:
    scenario, cfg = resolve(scenario_name)
    out: dict[str, list[bytes]] = defaultdict(list)
    LockstepRuntime(create_nodes(cfg, scenario), TICK, lambda t, msg: out[t].append(wire(msg))).run(n)
    return dict(out)


def ready(s: SyncStepper) -> bool:
    """Whether poll() would step now."""
    return not s.done and not s.missing(s.next_tick)


def distributed(scenario_name: str, n: int, seed: int) -> tuple[dict[str, list[bytes]], dict[str, SyncStepper]]:
    """Every node with its own SyncStepper; a bus that keeps each (reader, topic) FIFO, as DDS
    does for one writer, but interleaves topics, readers and node steps at random. Latched
    (sporadic) messages reach their readers before the producer's regular ones of the same
    tick (the adapter publishes them first)."""
    scenario, cfg = resolve(scenario_name)
    nodes = create_nodes(cfg, scenario)
    graph = Schedule.from_nodes(nodes, TICK)
    steppers = {node.name: SyncStepper(node, graph, n, timeout_s=1.0, clock=lambda: 0.0) for node in nodes}
    readers = defaultdict(list)
    for node in nodes:
        for port in node.inputs:
            readers[port.topic].append(node.name)
    qos = {p.topic: p.qos for node in nodes for p in node.outputs}
    queues: dict[tuple[str, str], deque] = defaultdict(deque)
    published: dict[str, list[bytes]] = defaultdict(list)
    rng = random.Random(seed)

    def publish(outputs):
        for topic, out in sorted(outputs.items(), key=lambda kv: qos[kv[0]] != "latched"):
            for msg in out if isinstance(out, list) else (out,):
                published[topic].append(wire(msg))
                for reader in readers[topic]:
                    copy = m.deserialize(m.serialize(msg), msg.__msgtype__)  # as on the wire
                    if qos[topic] == "latched":
                        steppers[reader].offer(topic, copy)
                    else:
                        queues[reader, topic].append(copy)

    while True:
        pending = [key for key, q in queues.items() if q]
        runnable = [s for s in steppers.values() if not s.done]
        if not pending and not runnable:
            break
        if not pending and not any(ready(s) for s in runnable):
            raise AssertionError("deadlock: " + ", ".join(f"{s.node.name} waits {s.missing(s.next_tick)}"
                                                         for s in runnable))
        if pending and (not runnable or rng.random() < 0.7):
            reader, topic = rng.choice(pending)
            steppers[reader].offer(topic, queues[reader, topic].popleft())
        else:
            for _k, outputs in rng.choice(runnable).poll():
                publish(outputs)
    return dict(published), steppers


@pytest.mark.parametrize("scenario, seed", [("load-step-1pct", 1), ("gen-trip-pid", 2), ("load-step-1pct", 3)])
def test_sync_stepping_equals_lockstep_in_any_arrival_order(scenario, seed):
    n = 130  # 1.3 s: seven MPC steps, 65 Kalman and PID steps, the events at t = 0
    expected = lockstep(scenario, n)
    got, steppers = distributed(scenario, n, seed)
    assert set(got) == set(expected)
    for topic in expected:
        assert len(got[topic]) == len(expected[topic]), topic
        assert got[topic] == expected[topic], topic
    assert all(s.done for s in steppers.values())
    assert sum(sum(s.stats.timeouts.values()) for s in steppers.values()) == 0
    assert steppers["plant_simulator"].stats.steps == n + 1
    assert steppers["vsg_controller"].stats.steps == n + 1


def test_owed_and_visible_ticks_follow_the_dataflow_order():
    scenario, cfg = resolve("load-step-1pct")
    graph = Schedule.from_nodes(create_nodes(cfg, scenario), TICK)
    # the Kalman filter (20 ms) before the local governor (20 ms, after the MPC), which applies
    # the setpoints: they come from the governor's previous step
    assert owed(graph, "kalman_filter", topics.SETPOINTS, 0) is None
    assert owed(graph, "kalman_filter", topics.SETPOINTS, 20) == 18
    assert owed(graph, "kalman_filter", topics.SETPOINTS, 22) == 20
    # the governor after the MPC (200 ms): this tick's request, or the last one
    assert owed(graph, "pid_governor", topics.MPC_SETPOINTS, 20) == 20
    assert owed(graph, "pid_governor", topics.MPC_SETPOINTS, 38) == 20
    assert limit(graph, "kalman_filter", topics.SETPOINTS, 20) == 19
    # the MPC after the Kalman filter: this tick's estimate
    assert owed(graph, "mpc_controller", topics.KALMAN, 20) == 20
    assert limit(graph, "mpc_controller", topics.KALMAN, 20) == 20
    # the plant is owed last tick's commands
    assert owed(graph, "plant_simulator", topics.VSG_COMMAND, 7) == 6
    assert owed(graph, "plant_simulator", topics.SETPOINTS, 7) == 6
    assert owed(graph, "plant_simulator", topics.SETPOINTS, 0) is None
    # sporadic topics are never owed, but are visible up to this tick
    assert owed(graph, "pll_estimator", topics.EVENTS, 5) is None
    assert limit(graph, "pll_estimator", topics.EVENTS, 5) == 5
    assert final_ticks(graph, 130)[topics.SETPOINTS] == 130
    assert final_ticks(graph, 130)[topics.MPC_SETPOINTS] == 120
    assert final_ticks(graph, 130)[topics.CLOCK] == 130
    assert topics.EVENTS not in final_ticks(graph, 130)
    assert (topics.EVENTS, m.GRID_EVENT, "latched") in graph.topics()
    assert [s.name for s in graph.consumers(topics.SETPOINTS)] == ["plant_simulator", "kalman_filter",
                                                                   "mpc_controller", "vsg_controller"]


def test_a_missing_input_times_out_and_is_counted():
    scenario, cfg = resolve("load-step-1pct")
    nodes = {n.name: n for n in create_nodes(cfg, scenario)}
    graph = Schedule.from_nodes(nodes.values(), TICK)
    now = [0.0]
    vsg = SyncStepper(nodes["vsg_controller"], graph, 10, timeout_s=2.0, clock=lambda: now[0])
    assert vsg.poll() == []  # nothing arrived: not even waiting yet
    vsg.offer(topics.FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.0))
    # tick 0: the setpoints (from the MPC, earlier in the order) are owed too
    assert vsg.missing(0) == [topics.SETPOINTS]
    now[0] = 1.9
    assert vsg.poll() == []
    now[0] = 2.1
    ((k, outputs),) = vsg.poll()
    assert k == 0 and topics.VSG_COMMAND in outputs
    assert vsg.stats.timeouts == {topics.SETPOINTS: 1}
    assert vsg.next_tick == 1 and vsg.seconds_to_timeout() is None


def test_messages_of_later_ticks_wait_for_their_tick():
    scenario, cfg = resolve("load-step-1pct")
    nodes = {n.name: n for n in create_nodes(cfg, scenario)}
    graph = Schedule.from_nodes(nodes.values(), TICK)
    vsg = SyncStepper(nodes["vsg_controller"], graph, 10, timeout_s=5.0, clock=lambda: 0.0)
    vsg.offer(topics.SETPOINTS, m.make(m.SETPOINTS, 0.0, p_g_ref=0.7))
    vsg.offer(topics.FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.0, delta_f=0.001))
    vsg.offer(topics.FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.01, delta_f=0.002))
    ((k, _),) = vsg.poll()[:1]
    assert k == 0
    # tick 1 stepped too (its frequency is there, setpoints owed are tick 0's); tick 2 waits
    # (for its frequency, and for the governor's setpoints of tick 2)
    assert vsg.next_tick == 2
    assert vsg.node.newest(topics.FREQUENCY).delta_f == 0.002
    assert vsg.missing(2) == [topics.FREQUENCY, topics.SETPOINTS]


def test_realtime_stepper_uses_the_newest_messages():
    scenario, cfg = resolve("load-step-1pct")
    nodes = {n.name: n for n in create_nodes(cfg, scenario)}
    graph = Schedule.from_nodes(nodes.values(), TICK)
    vsg = RealtimeStepper(nodes["vsg_controller"], graph)
    for k in range(3):
        vsg.offer(topics.FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, k * TICK, delta_f=0.001 * k))
    k, outputs = vsg.step(0.05)
    assert k == 5
    assert vsg.node.newest(topics.FREQUENCY).delta_f == pytest.approx(0.002)
    assert m.stamp_ns(outputs[topics.VSG_COMMAND]) == 50_000_000
    assert vsg.stats.steps == 1
