"""Who produces and who consumes each topic, each node's period and place in the dataflow
order (docs/architecture.md §4): what the sync clock of either transport (dds, rclpy) needs to know which
message a node is owed. Plain Python: importable in a DDS process and in an rclpy one.

A node due at tick k is owed, on each input with a producer in the run, the message that
producer published at its last due tick <= k if the producer comes before it in the dataflow
order (registry order), or <= k-1 if it comes after it (feedback). Topics with "latched" QoS
are sporadic (published only when something happens, e.g. /vshp/plant/events); "clock" is best
effort. Neither is waited for: a producer makes its latched messages of a tick arrive (acks)
before it publishes the rest, so they are in place when the regular ones are.

The schedule also carries the run's identity: `run_id` (a random token the launcher draws
per run) and `namespace`. Trust rule (docs/architecture.md §4; the USER_DATA as in §5), the
same for every transport: every writer of a run announces `vshp_run=<run_id>;` in its endpoint USER_DATA
(the `key=value;` list in which rmw already puts `typehash=`); a node uses a sample only if
its writer announces the node's own run id (`trusted_writer`). Anything else is foreign:
rejected, counted, logged. This stops cross-talk between runs and accidental publishers
(ros2 topic pub, another run); it is no defence against a deliberate spoofer, which only
DDS Security can give.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..nodes.base import NS, Node, normalize_namespace, topic_name

Endpoint = tuple[str, str, str]  # (topic, ROS type, QoS profile)
#: how a consumer is owed one topic: per producer in the run, (its period in ticks, its lag:
#: 0 if it comes before the consumer in the dataflow order, 1 if after it, i.e. feedback)
OwedRule = tuple[tuple[int, int], ...]

#: the USER_DATA key of an endpoint that names the run it belongs to
RUN_KEY = "vshp_run"


def new_run_id() -> str:
    """A fresh run id (12 hex digits)."""
    return secrets.token_hex(6)


def run_user_data(run_id: str) -> str:
    """The `key=value;` entry an endpoint of run `run_id` carries in its USER_DATA."""
    if ";" in run_id or "=" in run_id:
        raise InputError(f"--run-id: run id '{run_id}' may not contain ';' or '='")
    return f"{RUN_KEY}={run_id};"


def run_of_user_data(data: bytes | str | None) -> str | None:
    """The run id in an endpoint's USER_DATA (`k=v;` pairs), or None if it names none."""
    if not data:
        return None
    text = data.decode(errors="replace") if isinstance(data, bytes | bytearray) else data
    for pair in text.split(";"):
        key, sep, value = pair.partition("=")
        if sep and key.strip() == RUN_KEY:
            return value.strip()
    return None


def trusted_run(writer_run: str | None, run_id: str | None) -> bool:
    """The trust rule, on the run id a writer announced: a node of a launched run (a run id
    drawn by the launcher) trusts only its own run's writers; a node without one (started by
    hand, `vshp node` without --run-id / --schedule, or "" from a schedule built there) is in
    the ROS 2 way of trust, like any rclpy node: every writer of its domain and namespace, so
    that it can run in a loop with rclpy nodes and ROS tools (docs/architecture.md §4)."""
    return not run_id or writer_run == run_id


def trusted_writer(user_data: bytes | str | None, run_id: str | None) -> bool:
    """The trust rule on a writer's USER_DATA (see trusted_run)."""
    return trusted_run(run_of_user_data(user_data), run_id)


def stamp_ns_at(k: int, tick_s: float) -> int:
    """The header stamp (ns) of a message a node publishes at tick k (messages.stamp rounds
    t = k * tick_s the same way)."""
    return round(k * tick_s * 1e9)


def tick_at_ns(stamp_ns: int, tick_s: float) -> int:
    """The tick of a header stamp (ns): the inverse of stamp_ns_at."""
    return round(stamp_ns / stamp_ns_at(1, tick_s))


def owed_tick_by_rule(rule: OwedRule, k: int) -> int | None:
    """The sync stepping rule (docs/architecture.md §4), the one both transports step by: at
    tick k a consumer is owed, on a topic, the newest of its producers' messages stamped at the
    producer's last due tick <= k - lag (lag 1 for a producer after it in the dataflow order);
    None: nothing owed (every producer's first message is still to come)."""
    owed = -1
    for period, lag in rule:
        j = k - lag
        if j >= 0:
            j -= j % period
            if j > owed:
                owed = j
    return owed if owed >= 0 else None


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
    run_id: str = ""  # "" for a schedule built by a lone `vshp node` (see --run-id)
    namespace: str = NS  # topics on the wire: nodes.base.topic_name(topic, namespace)

    @classmethod
    def from_nodes(cls, nodes: Iterable[Node], tick_s: float, run_id: str = "",
                   namespace: str | None = None) -> Schedule:
        specs = tuple(
            NodeSpec(n.name, i, n.period_ticks,
                     tuple((p.topic, p.msg_type, p.qos) for p in n.inputs),
                     tuple((p.topic, p.msg_type, p.qos) for p in n.outputs))
            for i, n in enumerate(nodes))
        run_user_data(run_id)  # validates
        return cls(tick_s, specs, run_id, normalize_namespace(namespace))

    def with_identity(self, run_id: str | None = None, namespace: str | None = None) -> Schedule:
        """This schedule with another run id and/or namespace (None: keep)."""
        rid = self.run_id if run_id is None else run_id
        run_user_data(rid)
        ns = self.namespace if namespace is None else normalize_namespace(namespace)
        return Schedule(self.tick_s, self.nodes, rid, ns)

    def wire(self, topic: str) -> str:
        """A canonical topic's name on the wire in this run's namespace."""
        return topic_name(topic, self.namespace)

    def to_dict(self) -> dict[str, Any]:
        return {"tick_s": self.tick_s, "run_id": self.run_id, "namespace": self.namespace,
                "nodes": [{"name": s.name, "order": s.order, "period_ticks": s.period_ticks,
                           "inputs": [list(e) for e in s.inputs], "outputs": [list(e) for e in s.outputs]}
                          for s in self.nodes]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Schedule:
        return cls(float(data["tick_s"]), tuple(
            NodeSpec(d["name"], int(d["order"]), int(d["period_ticks"]),
                     tuple(tuple(e) for e in d["inputs"]), tuple(tuple(e) for e in d["outputs"]))
            for d in data["nodes"]), str(data.get("run_id", "")),
            normalize_namespace(data.get("namespace")))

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

    def owed_rule(self, consumer: str, topic: str, qos: str | None = None) -> OwedRule:
        """How `consumer` is owed `topic` (see `owed_tick_by_rule`): only producers that publish
        it with QoS profile `qos` count, if given. Precompute it where it is used every tick."""
        me = self.spec(consumer)
        return tuple((p.period_ticks, 0 if p.order < me.order else 1) for p in self.producers(topic, qos))

    def owed_tick(self, consumer: str, topic: str, k: int, qos: str | None = None) -> int | None:
        """The tick of the newest message on `topic` that `consumer` due at tick k must have
        before it steps (None: nothing owed); only producers that publish `topic` with QoS
        profile `qos` count, if given."""
        return owed_tick_by_rule(self.owed_rule(consumer, topic, qos), k)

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
