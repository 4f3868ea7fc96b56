"""What the dds and the rclpy transports share: the sync stepping rule (transport/schedule.py)
and the node-side timeout defaults (transport/timeouts.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from vshp_ros.config import resolve
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.transport import timeouts
from vshp_ros.transport.dds.node_main import parser
from vshp_ros.transport.rclpy_adapter.params import RuntimeSettings
from vshp_ros.transport.rclpy_adapter.sync import SyncStepper
from vshp_ros.transport.schedule import Schedule, owed_tick_by_rule

REPO = Path(__file__).resolve().parents[1]


def _reference_owed(schedule: Schedule, consumer: str, topic: str, k: int) -> int | None:
    """By enumeration: the newest tick at which a producer of `topic` publishes that `consumer`
    at tick k must have seen (producers after it in the order: up to k-1 only)."""
    me = schedule.spec(consumer)
    best = None
    for p in schedule.producers(topic):
        upto = k if p.order < me.order else k - 1
        published = [j for j in range(0, upto + 1) if j % p.period_ticks == 0]
        if published:
            best = max(published) if best is None else max(best, max(published))
    return best


@pytest.mark.parametrize("scenario", ["load-step-1pct", "gen-trip-pid"])
def test_the_one_sync_rule_matches_an_enumeration_of_every_producers_ticks(scenario):
    sc, cfg = resolve(scenario)
    nodes = create_nodes(cfg, sc)
    schedule = Schedule.from_nodes(nodes, nodes[0].tick_s)
    checked = 0
    for spec in schedule.nodes:
        for topic, _type, qos in spec.inputs:
            if qos != "data" or not schedule.producers(topic):
                continue
            rule = schedule.owed_rule(spec.name, topic)
            for k in range(0, 130):
                want = _reference_owed(schedule, spec.name, topic, k)
                assert owed_tick_by_rule(rule, k) == want, (spec.name, topic, k)
                assert schedule.owed_tick(spec.name, topic, k) == want
                checked += 1
    assert checked >= 3 * 130  # the plant is owed its commands, the controllers its measurement


def test_the_rclpy_stepper_waits_for_what_the_rule_owes():
    sc, cfg = resolve("load-step-1pct")
    nodes = {n.name: n for n in create_nodes(cfg, sc)}
    schedule = Schedule.from_nodes(nodes.values(), nodes["plant_simulator"].tick_s)
    plant = SyncStepper(nodes["plant_simulator"], schedule, 40, timeout_s=1.0, clock=lambda: 0.0)
    for k in (0, 1, 20, 21):
        owed = {t for t in plant.buffer
                if owed_tick_by_rule(schedule.owed_rule("plant_simulator", t, "data"), k) is not None}
        assert set(plant.missing(k)) == owed
    assert plant.missing(0) == []  # nothing is owed before anyone's first tick
    assert "/vshp/vsg/command" in plant.missing(1)


def test_the_node_side_defaults_are_one_value_for_both_transports():
    args = parser().parse_args(["plant_simulator"])
    runtime = RuntimeSettings()
    assert args.discovery_timeout == runtime.discovery_timeout_s == timeouts.DISCOVERY_TIMEOUT_S
    transport = yaml.safe_load((REPO / "config" / "transport.yaml").read_text())
    sync_s = transport["run"]["ros__parameters"]["dds_transport"]["sync_timeout_s"]
    assert runtime.timeout_s == sync_s == timeouts.SYNC_INPUT_TIMEOUT_S
    # a node gives up on discovery (and says so) before the launcher fails the run for it
    assert timeouts.DISCOVERY_TIMEOUT_S < timeouts.READY_TIMEOUT_S
