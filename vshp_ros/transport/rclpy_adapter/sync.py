"""The clock modes of docs/architecture.md §4 for one node among others, independent of rclpy.

The run's `Schedule` (transport/schedule.py, shared with the dds transport) knows who produces
and who consumes each topic, with periods and dataflow order. A node due at tick k is *owed*,
on each regular ("data") input with a producer in the run, the message that producer
published at its last due tick <= k if the producer comes earlier in the dataflow order, or
<= k-1 if it comes later (feedback); it is handed exactly the messages stamped up to that tick
(`limit`), so the numbers equal the in-process lockstep run. Sporadic ("latched") topics such
as /vshp/plant/events are never waited for.

`SyncStepper` offers what arrives to the binding core (transport/binding.py: stamp admission,
the ordered queue, delivery; the same rules as the dds transport) and steps the node through
its due ticks as soon as what it is owed is there, or when it has waited `timeout_s` (the miss
is counted per topic). `RealtimeStepper` hands the node the newest messages and steps when told to.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ...nodes.base import Node
from ..binding import STAMP_TOL_NS, Inputs, RealtimeClock, SyncClock
from ..schedule import Schedule, owed_tick_by_rule, stamp_ns_at

Clock = Callable[[], float]


#: the only QoS profile a sync stepper waits for (latched and clock topics are never owed)
OWED_QOS = "data"


def owed(schedule: Schedule, consumer: str, topic: str, k: int) -> int | None:
    """The tick whose message on `topic` `consumer` must have before stepping at k (regular
    "data" topics only: latched and clock ones are never waited for); the rule of
    schedule.owed_tick_by_rule, which the dds runner steps by too."""
    return schedule.owed_tick(consumer, topic, k, qos=OWED_QOS)


def limit(schedule: Schedule, consumer: str, topic: str, k: int) -> int:
    """Newest tick of `topic` that `consumer` may see when it steps at tick k: k-1 if its
    producers come after it in the dataflow order (feedback), else k."""
    return k - 1 if schedule.is_upstream(consumer, topic) is False else k


def final_ticks(schedule: Schedule, n: int) -> dict[str, int]:
    """topic -> stamp tick of the last regular message on it in a run of ticks 0..n."""
    out: dict[str, int] = {}
    for s in schedule.nodes:
        for topic, _, qos in s.outputs:
            if qos in ("data", "clock"):
                out[topic] = max(out.get(topic, -1), s.last_due(n))
    return out


@dataclass
class StepperStats:
    steps: int = 0
    timeouts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    missed_deadlines: int = 0
    skipped_ticks: int = 0  # realtime: due ticks never stepped (a gap longer than the catch-up bound)
    caught_up_ticks: int = 0  # realtime: due ticks stepped late, after a later tick's /clock
    wait_s: float = 0.0

    def report(self) -> dict[str, Any]:
        """The counters a node reports (its metrics.json entry and its /diagnostics)."""
        return {"steps": self.steps, "sync_timeouts": dict(self.timeouts), "missed_deadlines": self.missed_deadlines,
                "skipped_ticks": self.skipped_ticks, "caught_up_ticks": self.caught_up_ticks}


class _Bound:
    """A node behind the binding core (transport/binding.Inputs): what arrives is offered
    there (trust, decoding, stamp admission, ordered queue) and delivered from there."""

    def __init__(self, node: Node, schedule: Schedule, time_: Any):
        self.node, self.schedule = node, schedule
        self.time = time_
        # the trust rule is the run's (schedule.trusted_run); rclpy knows a message's writer
        # only from the graph, so the node tells `offer` the run its writers announce (trust.py)
        self.inputs = Inputs(node, schedule, time_)
        self.stats = StepperStats()

    @property
    def buffer(self) -> dict[str, Any]:
        """topic -> the queue of admitted, undelivered (stamp_ns, msg) of each input."""
        return {t: ib.buffer for t, ib in self.inputs.inboxes.items()}

    def offer(self, topic: str, data: bytes | Any, writer: tuple[str | None, str] | None = None) -> bool:
        """A message arrived on input `topic` (CDR bytes, or a decoded message) from `writer`
        ((announced run id, description); None: a writer of this run); whether the binding
        core admitted it (a refusal is counted by reason, Node.reject)."""
        inbox = self.inputs.inboxes.get(topic)
        if inbox is None:
            return False
        if writer is None:
            return self.inputs.offer(inbox, data, trusted=True)
        return self.inputs.offer(inbox, data, writer_run=writer[0], writer=writer[1])

    def _tick(self, k: int) -> dict[str, Any]:
        out = self.node.tick(k * self.schedule.tick_s)
        self.stats.steps += 1
        return out


class SyncStepper(_Bound):
    """Steps one node through its due ticks 0..n under the sync clock."""

    def __init__(self, node: Node, schedule: Schedule, n: int, timeout_s: float, clock: Clock = time.monotonic):
        super().__init__(node, schedule, SyncClock(schedule.tick_s))
        self.due = list(range(0, n + 1, schedule.spec(node.name).period_ticks))
        self.timeout_s, self.clock = timeout_s, clock
        #: per input, how it is owed (precomputed: `missing` runs on every message)
        self._rules = {t: schedule.owed_rule(node.name, t, OWED_QOS) for t in self.inputs.inboxes}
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
        tick_s = self.schedule.tick_s
        for topic, rule in self._rules.items():
            j = owed_tick_by_rule(rule, k)
            if j is not None and self.inputs.inboxes[topic].newest_ns < stamp_ns_at(j, tick_s) - STAMP_TOL_NS:
                out.append(topic)
        return out

    def start_waiting(self) -> None:
        """Start the timeout clock of the next tick (the plant does so after each step;
        others start it when the first message arrives)."""
        if self._wait_start is None:
            self._wait_start = self.clock()

    def offer(self, topic: str, data: bytes | Any, writer: tuple[str | None, str] | None = None) -> bool:
        ok = super().offer(topic, data, writer)
        if ok:  # a rejected message says nothing of upstream's progress
            self.start_waiting()
        return ok

    def poll(self) -> list[tuple[int, dict[str, Any]]]:
        """Step every due tick whose inputs are complete (or timed out); their outputs."""
        stepped = []
        while not self.done:
            k = self.due[self._next]
            self.time.at(k)
            missing = self.missing(k)
            if missing:
                if self._wait_start is None or self.clock() - self._wait_start < self.timeout_s:
                    break
                for topic in missing:
                    self.stats.timeouts[topic] += 1
            if self._wait_start is not None:
                self.stats.wait_s += self.clock() - self._wait_start
            self.inputs.deliver(k)
            stepped.append((k, self._tick(k)))
            self._next += 1
            if not self.done:
                self.time.at(self.due[self._next])
            # messages already queued for later ticks mean upstream is at work: time the wait
            self._wait_start = self.clock() if any(ib.buffer for ib in self.inputs.inboxes.values()) else None
        return stepped

    def seconds_to_timeout(self) -> float | None:
        if self.done or self._wait_start is None:
            return None
        return max(0.0, self.timeout_s - (self.clock() - self._wait_start))


class RealtimeStepper(_Bound):
    """Realtime clock: the node steps when its timer fires, with the newest messages. Its
    time for the stamp checks is `source()` (ns; the rclpy node gives the newest /clock, the
    plant its own tick); without one, each input's first message sets its offset."""

    def __init__(self, node: Node, schedule: Schedule, source: Callable[[], int] | None = None, rtf: float = 1.0):
        rt = RealtimeClock(schedule.tick_s, rtf, common_start=source is not None, source=source)
        super().__init__(node, schedule, rt)

    def step(self, t: float, catch_up: bool = False) -> tuple[int, dict[str, Any]]:
        """Step at t with the newest inputs; `catch_up` (a due tick stepped late, after a later
        one's /clock): with the inputs up to its own tick, as the sync clock delivers them."""
        k = round(t / self.schedule.tick_s)
        self.inputs.deliver(k if catch_up else None)
        return k, self._tick(k)
