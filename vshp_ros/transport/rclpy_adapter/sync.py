"""The clock modes of DESIGN.md §4 for one node among others, independent of rclpy.

`Graph` knows who produces and who consumes each topic, with periods and dataflow order. A
node due at tick k is *owed*, on each regular ("data") input with a producer in the run, the
message that producer published at its last due tick <= k if the producer comes earlier in
the dataflow order, or <= k-1 if it comes later (feedback); it is handed exactly the messages
stamped up to that tick, so the numbers equal the in-process lockstep run. Sporadic
("latched") topics such as /vshp/plant/events are never waited for.

`SyncStepper` buffers what arrives and steps the node through its due ticks as soon as what
it is owed is there, or when it has waited `timeout_s` (the miss is counted per topic).
`RealtimeStepper` hands the node the newest messages and steps when told to.

(transport/dds/schedule.py holds the same rule for the DDS transport; that package must not be
imported in a process that loads rclpy, hence this twin.)
"""

from __future__ import annotations

import time
from collections import defaultdict, deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ... import messages as m
from ...nodes.base import Node

Clock = Callable[[], float]


@dataclass(frozen=True)
class Spec:
    name: str
    order: int
    period_ticks: int
    inputs: tuple[tuple[str, str, str], ...]   # (topic, type, qos)
    outputs: tuple[tuple[str, str, str], ...]

    def last_due(self, k: int) -> int | None:
        return None if k < 0 else k - k % self.period_ticks


class Graph:
    """The nodes of a run in dataflow order (registry.node_names)."""

    def __init__(self, specs: Iterable[Spec], tick_s: float):
        self.specs = {s.name: s for s in specs}
        self.tick_s = tick_s
        self.tick_ns = round(tick_s * 1e9)

    @classmethod
    def from_nodes(cls, nodes: Iterable[Node], tick_s: float) -> Graph:
        return cls((Spec(n.name, i, n.period_ticks,
                         tuple((p.topic, p.msg_type, p.qos) for p in n.inputs),
                         tuple((p.topic, p.msg_type, p.qos) for p in n.outputs))
                    for i, n in enumerate(nodes)), tick_s)

    def producers(self, topic: str) -> list[Spec]:
        return [s for s in self.specs.values() if any(o[0] == topic for o in s.outputs)]

    def consumers(self, topic: str) -> list[Spec]:
        return [s for s in self.specs.values() if any(i[0] == topic for i in s.inputs)]

    def topics(self) -> dict[str, tuple[str, str]]:
        """topic -> (type, qos) of everything published in the run."""
        out: dict[str, tuple[str, str]] = {}
        for s in sorted(self.specs.values(), key=lambda s: s.order):
            for topic, typename, qos in s.outputs:
                out.setdefault(topic, (typename, qos))
        return out

    def limit(self, consumer: str, topic: str, k: int) -> int:
        """Newest tick of `topic` that `consumer` may see when it steps at tick k."""
        me = self.specs[consumer]
        producers = self.producers(topic)
        if producers and all(p.order > me.order for p in producers):
            return k - 1
        return k

    def owed(self, consumer: str, topic: str, k: int) -> int | None:
        """The tick whose message on `topic` `consumer` must have before stepping at k."""
        me = self.specs[consumer]
        owed = None
        for p in self.producers(topic):
            if next(qos for t, _, qos in p.outputs if t == topic) != "data":
                continue
            j = p.last_due(k if p.order < me.order else k - 1)
            if j is not None:
                owed = j if owed is None else max(owed, j)
        return owed

    def final_ticks(self, n: int) -> dict[str, int]:
        """topic -> stamp tick of the last regular message on it in a run of ticks 0..n."""
        out = {}
        for s in self.specs.values():
            for topic, _, qos in s.outputs:
                if qos in ("data", "clock"):
                    out[topic] = max(out.get(topic, -1), s.last_due(n))
        return out

    def due_ticks(self, name: str, n: int) -> range:
        return range(0, n + 1, self.specs[name].period_ticks)

    def tick_of(self, msg: Any) -> int:
        return round(m.stamp_ns(msg) / self.tick_ns)


@dataclass
class StepperStats:
    steps: int = 0
    timeouts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    deadline_misses: int = 0
    wait_s: float = 0.0


class _Buffered:
    def __init__(self, node: Node, graph: Graph):
        self.node, self.graph = node, graph
        self.buffer: dict[str, deque[tuple[int, Any]]] = {p.topic: deque() for p in node.inputs}
        self.newest_tick: dict[str, int] = {}
        self.stats = StepperStats()

    def offer(self, topic: str, msg: Any) -> None:
        """A message arrived on input `topic` (valid or not: the node judges it when stepping)."""
        if topic not in self.buffer:
            return
        k = self.graph.tick_of(msg)
        self.buffer[topic].append((k, msg))
        self.newest_tick[topic] = max(self.newest_tick.get(topic, k), k)

    def _deliver(self, limits: Mapping[str, int | None]) -> None:
        for topic, queue in self.buffer.items():
            limit = limits.get(topic)
            while queue and (limit is None or queue[0][0] <= limit):
                self.node.receive(topic, queue.popleft()[1])

    def _tick(self, k: int) -> dict[str, Any]:
        out = self.node.tick(k * self.graph.tick_s)
        self.stats.steps += 1
        return out


class SyncStepper(_Buffered):
    """Steps one node through its due ticks 0..n under the sync clock."""

    def __init__(self, node: Node, graph: Graph, n: int, timeout_s: float, clock: Clock = time.monotonic):
        super().__init__(node, graph)
        self.due = list(graph.due_ticks(node.name, n))
        self.timeout_s, self.clock = timeout_s, clock
        self._next = 0
        self._wait_start: float | None = None

    @property
    def done(self) -> bool:
        return self._next >= len(self.due)

    @property
    def next_tick(self) -> int | None:
        return None if self.done else self.due[self._next]

    def missing(self, k: int) -> list[str]:
        """Inputs whose owed message for tick k has not arrived."""
        out = []
        for topic in self.buffer:
            owed = self.graph.owed(self.node.name, topic, k)
            if owed is not None and self.newest_tick.get(topic, -1) < owed:
                out.append(topic)
        return out

    def start_waiting(self) -> None:
        """Start the timeout clock of the next tick (the plant does so after each step;
        others start it when the first message arrives)."""
        if self._wait_start is None:
            self._wait_start = self.clock()

    def offer(self, topic: str, msg: Any) -> None:
        super().offer(topic, msg)
        self.start_waiting()

    def poll(self) -> list[tuple[int, dict[str, Any]]]:
        """Step every due tick whose inputs are complete (or timed out); their outputs."""
        stepped = []
        while not self.done:
            k = self.due[self._next]
            missing = self.missing(k)
            if missing:
                if self._wait_start is None or self.clock() - self._wait_start < self.timeout_s:
                    break
                for topic in missing:
                    self.stats.timeouts[topic] += 1
            if self._wait_start is not None:
                self.stats.wait_s += self.clock() - self._wait_start
            self._deliver({t: self.graph.limit(self.node.name, t, k) for t in self.buffer})
            stepped.append((k, self._tick(k)))
            self._next += 1
            # messages already queued for later ticks mean upstream is at work: time the wait
            self._wait_start = self.clock() if any(self.buffer.values()) else None
        return stepped

    def seconds_to_timeout(self) -> float | None:
        if self.done or self._wait_start is None:
            return None
        return max(0.0, self.timeout_s - (self.clock() - self._wait_start))


class RealtimeStepper(_Buffered):
    """Realtime clock: the node steps when its timer fires, with the newest messages."""

    def step(self, t: float) -> tuple[int, dict[str, Any]]:
        k = round(t / self.graph.tick_s)
        self._deliver({})
        return k, self._tick(k)


def step_time_stats(times_ms: list[float]) -> dict[str, float]:
    if not times_ms:
        return {"count": 0}
    s = sorted(times_ms)
    pick = lambda q: s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]  # noqa: E731
    return {"count": len(s), "p50_ms": pick(0.5), "p99_ms": pick(0.99), "max_ms": s[-1]}
