"""A run's bag turned into results in one streaming pass, merged by stamp (issue 18 item 6,
issue 17 item 6): the same timeseries.csv and metrics as the live stream, also when the bag
is in arrival order (`ros2 bag record`) rather than stamp order."""

from __future__ import annotations

import json
import random

import pytest

from vshp_ros import bag
from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.nodes import base as topics
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.orchestrator import hard_limits
from vshp_ros.results import ResultStream, merge_by_stamp, stream_bag
from vshp_ros.transport.inproc import LockstepRuntime


def _recorded_run(tmp_path, seconds: float, jitter_s: float = 0.0, seed: int = 0, namespace: str | None = None):
    """A lockstep run into a live ResultStream and into a bag whose log times are the stamps
    plus up to `jitter_s` (the arrival order a recorder sees), topics in `namespace`."""
    scenario, cfg = resolve("load-step-1pct")
    nodes = create_nodes(cfg, scenario)
    limits = hard_limits(cfg, nodes)
    produced = {p.topic for n in nodes for p in n.outputs}
    live = ResultStream(limits, produced, tmp_path / "live.csv")
    rng = random.Random(seed)
    port_types = {p.topic: p.msg_type for n in nodes for p in n.outputs}
    wire = {t: topics.topic_name(t, namespace) for t in port_types}
    writer = bag.BagWriter(tmp_path / "bag", [(wire[t], typ, "data") for t, typ in sorted(port_types.items())])

    def both(topic, msg):
        live(topic, msg)
        if topic in port_types:
            writer.write(wire[topic], m.stamp_ns(msg) + int(rng.uniform(0, jitter_s) * 1e9), m.serialize(msg))

    LockstepRuntime(nodes, 0.01, both).run(int(round(seconds / 0.01)))
    writer.close()
    return live.metrics(), limits, produced


@pytest.mark.parametrize("jitter_s", [0.0, 0.3], ids=["stamp-order", "arrival-order"])
def test_a_bag_streams_to_the_results_of_the_live_run(tmp_path, jitter_s):
    metrics, limits, produced = _recorded_run(tmp_path, 3.0, jitter_s)
    again = ResultStream(limits, produced, tmp_path / "bag.csv")
    assert stream_bag(tmp_path / "bag", again) == {}
    assert json.dumps(again.metrics(), default=float) == json.dumps(metrics, default=float)
    assert (tmp_path / "bag.csv").read_text() == (tmp_path / "live.csv").read_text()


def test_a_message_later_than_the_window_is_counted_and_left_out():
    def msg(t):
        return m.make(m.SETPOINTS, t)

    stream = [(topics.STATE, m.make(m.PLANT_STATE, 0.0)), (topics.SETPOINTS, msg(0.5)),
              (topics.STATE, m.make(m.PLANT_STATE, 5.0)),
              (topics.SETPOINTS, msg(0.2)),  # behind what was already handed on: late
              (topics.SETPOINTS, msg(4.0))]  # 1 s behind the newest: within the window
    late: dict[str, int] = {}
    out = [(t, s) for t, s, _ in merge_by_stamp(stream, window_s=2.0, late=late)]
    assert late == {topics.SETPOINTS: 1}
    assert out == [(topics.STATE, 0), (topics.SETPOINTS, 500_000_000), (topics.SETPOINTS, 4_000_000_000),
                   (topics.STATE, 5_000_000_000)]


def test_the_plant_state_comes_first_at_each_stamp_and_memory_holds_only_the_window():
    n = 5000
    stream = []
    for k in range(n):  # the estimate of each tick arrives before the state it estimates
        stream.append((topics.KALMAN, m.make(m.HYDRAULIC_ESTIMATE, k * 0.01)))
        stream.append((topics.STATE, m.make(m.PLANT_STATE, k * 0.01)))
    taken = 0

    def source():
        nonlocal taken
        for item in stream:
            taken += 1
            yield item

    out, held = [], 0
    for item in merge_by_stamp(source(), window_s=0.05):
        out.append(item)
        held = max(held, taken - len(out))
    assert [t for t, _, _ in out[:4]] == [topics.STATE, topics.KALMAN, topics.STATE, topics.KALMAN]
    assert len(out) == 2 * n and [s for _, s, _ in out] == sorted(s for _, s, _ in out)
    assert held <= 2 * 7  # about the window's ticks (0.05 s of 0.01 s ticks, two topics), not the run
