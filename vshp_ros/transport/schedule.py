"""Who produces and who consumes each topic, each node's period and place in the dataflow
order (DESIGN.md §4): what the sync clock of either transport (dds, rclpy) needs to know which
message a node is owed. Plain Python: importable in a DDS process and in an rclpy one.

A node due at tick k is owed, on each input with a producer in the run, the message that
producer published at its last due tick <= k if the producer comes before it in the dataflow
order (registry order), or <= k-1 if it comes after it (feedback). Topics with "latched" QoS
are sporadic (published only when something happens, e.g. /vshp/plant/events); "clock" is best
effort. Neither is waited for: a producer makes its latched messages of a tick arrive (acks)
before it publishes the rest, so they are in place when the regular ones are.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..nodes.base import Node

Endpoint = tuple[str, str, str]  # (topic, ROS type, QoS profile)


def stamp_ns_at(k: int, tick_s: float) -> int:
    """The header stamp (ns) of a message a node publishes at tick k (messages.stamp rounds
    t = k * tick_s the same way)."""
    return round(k * tick_s * 1e9)


def tick_at_ns(stamp_ns: int, tick_s: float) -> int:
    """The tick of a header stamp (ns): the inverse of stamp_ns_at."""
    return round(stamp_ns / stamp_ns_at(1, tick_s))


@dataclass(frozen=True)
class NodeSpec:
    name: str
    order: int
    period_ticks: int
    inputs: tuple[Endpoint, ...]
    outputs: tuple[Endpoint, ...]

    def last_due(self, k: int) -> int | None:
        """This node's last due tick <= k (None before tick 0)."""
        return None if k < 0 else k - k % self.period_ticks


@dataclass(frozen=True)
class Schedule:
    tick_s: float
    nodes: tuple[NodeSpec, ...]

    @classmethod
    def from_nodes(cls, nodes: Iterable[Node], tick_s: float) -> Schedule:
        specs = tuple(
            NodeSpec(n.name, i, n.period_ticks,
                     tuple((p.topic, p.msg_type, p.qos) for p in n.inputs),
                     tuple((p.topic, p.msg_type, p.qos) for p in n.outputs))
            for i, n in enumerate(nodes))
        return cls(tick_s, specs)

    def to_dict(self) -> dict[str, Any]:
        return {"tick_s": self.tick_s,
                "nodes": [{"name": s.name, "order": s.order, "period_ticks": s.period_ticks,
                           "inputs": [list(e) for e in s.inputs], "outputs": [list(e) for e in s.outputs]}
                          for s in self.nodes]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Schedule:
        return cls(float(data["tick_s"]), tuple(
            NodeSpec(d["name"], int(d["order"]), int(d["period_ticks"]),
                     tuple(tuple(e) for e in d["inputs"]), tuple(tuple(e) for e in d["outputs"]))
            for d in data["nodes"]))

    def write(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def read(cls, path: Path) -> Schedule:
        return cls.from_dict(json.loads(Path(path).read_text()))

    # -- queries ----------------------------------------------------------------------------
    def spec(self, name: str) -> NodeSpec:
        for s in self.nodes:
            if s.name == name:
                return s
        raise KeyError(f"node '{name}' is not in this run ({', '.join(s.name for s in self.nodes)})")

    def producers(self, topic: str, qos: str | None = None) -> list[NodeSpec]:
        """The nodes that publish `topic` (with QoS profile `qos`, if given)."""
        return [s for s in self.nodes if any(e[0] == topic and (qos is None or e[2] == qos) for e in s.outputs)]

    def consumers(self, topic: str) -> list[NodeSpec]:
        return [s for s in self.nodes if any(e[0] == topic for e in s.inputs)]

    def topics(self) -> list[Endpoint]:
        """Every topic some node of the run publishes, once, in node order."""
        seen: dict[str, Endpoint] = {}
        for s in self.nodes:
            for e in s.outputs:
                seen.setdefault(e[0], e)
        return list(seen.values())

    def publish_order(self, producer: str, outputs: Iterable[Endpoint] | None = None) -> list[str]:
        """The order in which `producer` publishes its regular (not latched) outputs of a
        tick (`outputs`: its endpoints, by default its NodeSpec's): topics another node waits
        for first, those only the recorder reads last. The dds runner writes in this order;
        its sync barrier uses it to wake only on the last of a producer's owed topics."""
        waited = {e[0] for s in self.nodes if s.name != producer for e in s.inputs}
        ends = self.spec(producer).outputs if outputs is None else outputs
        regular = [e[0] for e in ends if e[2] != "latched"]
        return [t for t in regular if t in waited] + [t for t in regular if t not in waited]

    def owed_tick(self, consumer: str, topic: str, k: int, qos: str | None = None) -> int | None:
        """The tick of the newest message on `topic` that `consumer` due at tick k must have
        before it steps (None: nothing owed); only producers that publish `topic` with QoS
        profile `qos` count, if given."""
        me = self.spec(consumer)
        owed = None
        for p in self.producers(topic, qos):
            j = p.last_due(k if p.order < me.order else k - 1)
            if j is not None:
                owed = j if owed is None else max(owed, j)
        return owed

    def owed_ns(self, consumer: str, topic: str, k: int) -> int | None:
        """The stamp (ns) of the newest message on `topic` that `consumer` due at tick k must
        have before it steps (None: nothing owed)."""
        j = self.owed_tick(consumer, topic, k)
        return None if j is None else stamp_ns_at(j, self.tick_s)

    def is_upstream(self, consumer: str, topic: str) -> bool | None:
        """True if every producer of `topic` comes before `consumer` in the order, False if
        every one comes after, None if the topic has no producer in the run."""
        me = self.spec(consumer)
        orders = [p.order < me.order for p in self.producers(topic)]
        if not orders:
            return None
        if all(orders):
            return True
        if not any(orders):
            return False
        raise ValueError(f"{topic}: producers both before and after {consumer} in the dataflow order")
