"""The binding core: the rules every transport applies between the wire and a plain node
(nodes/base.py), written once (docs/architecture.md §4). dds (dds/runner.py) and rclpy
(rclpy_adapter/node.py) only move bytes: they hand each sample to `Inputs.offer` with what
they know of its writer, and publish what `Node.tick` returns.

For every sample, in this order (the reasons of nodes/base.REJECT_REASONS):
- trust: its writer must announce this run's id (schedule.trusted_run), else "foreign";
- decoding: undecodable bytes are "invalid";
- stamp admission (`Node.admit_stamp`): within one tick (realtime) or one producer period plus a
  tick (sync) of the node's time, else "future"; not before the staleness window, else "stale";
- the ordered queue: admitted samples are queued per input in stamp order, so nothing queues in
  front of good data;
- delivery (`deliver`): sync, the samples a node due at tick k is owed (stamped <= t_k from
  producers before it, < t_k from those after it); realtime, all of them. `Node.receive` then
  rejects NaN, Inf, out-of-limit ("invalid") and older-than-accepted ("out_of_order") ones.

The node's time for the stamp checks is a clock object that owns its state: `SyncClock` (the
tick being worked on, or the newest admitted stamp of a barrier input) or `RealtimeClock` (a
wall clock since a common start times the real-time factor, or a time source the transport
gives, such as the newest /clock). The sync barrier asks `owed(k)` and `missing(...)`; the
report (`report()`) is the part of a node's metrics.json entry both transports share.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .. import messages as m
from ..nodes.base import Node, Port
from ..stats import Samples, summary
from .schedule import OwedRule, Schedule, owed_tick_by_rule, stamp_ns_at, trusted_run

#: stamps closer than this count as equal (ticks are 10 ms apart)
STAMP_TOL_NS = 1000
#: realtime clock: a stamp may be this much (sim seconds, times the rtf) older than the
#: staleness window allows, for delivery latency
REALTIME_LATENCY_MARGIN_S = 0.1
#: foreign writers remembered per input (for the report)
FOREIGN_WRITERS_KEPT = 20


@dataclass
class Inbox:
    """One input of a bound node: its place in the run and its ordered queue."""

    port: Port
    upstream: bool | None  # producers before this node / after it / none in the run
    barrier: bool  # the sync clock waits for it (data QoS with a producer in the run)
    owed_rule: OwedRule = ()  # per producer: (period_ticks, 0 before me / 1 after); schedule.owed_rule
    producer_period: int = 1  # ticks, the longest of its producers in the run (1 if none)
    wire: str = ""  # the topic's name on the wire (namespace applied)
    buffer: deque = field(default_factory=deque)  # (stamp_ns, msg), not yet delivered
    newest_ns: int = -(1 << 62)  # newest admitted stamp (nothing yet)
    taken: int = 0
    latency_ms: Samples = field(default_factory=Samples)
    timeouts: int = 0
    foreign: int = 0  # samples from writers outside the run
    foreign_writers: dict = field(default_factory=dict)  # writer id -> announced run id
    clock_offset_ns: int | None = None  # realtime without a common start: producer's - ours
    future_since_ns: int | None = None  # by hand: our time since every sample was refused as 'future'
    offset_relearnt: int = 0

    @property
    def topic(self) -> str:
        return self.port.topic


class SyncClock:
    """The sync clock's time for the stamp checks: the tick being worked on, or the newest
    stamp admitted on a barrier input if that is later."""

    name = "sync"

    def __init__(self, tick_s: float):
        self.tick_s = tick_s
        self.now_k = 0
        self.newest_barrier_ns = 0

    def at(self, k: int) -> None:
        self.now_k = k

    def now_ns(self) -> int:
        return max(self.newest_barrier_ns, stamp_ns_at(self.now_k, self.tick_s))

    def admitted(self, inbox: Inbox, stamp: int) -> None:
        if inbox.barrier and stamp > self.newest_barrier_ns:
            self.newest_barrier_ns = stamp

    def window(self, inbox: Inbox, stale_s: float | None) -> tuple[int, int | None, int | None, int | None]:
        """(now, lead, window, stale reference) in ns: 'future' counts from the newest stamp of
        the input sequence (a producer may run ahead by its period plus a tick), 'stale' from
        the tick the node is at (a node that lags its producers still takes their older ones)."""
        tick_ns = stamp_ns_at(1, self.tick_s)
        window = None if stale_s is None else max(round(stale_s * 1e9), (inbox.producer_period + 1) * tick_ns)
        lead = (inbox.producer_period + 1) * tick_ns + STAMP_TOL_NS
        return self.now_ns(), lead, window, stamp_ns_at(self.now_k, self.tick_s)


class RealtimeClock:
    """The realtime clock's time for the stamp checks: monotonic time since `t0_mono` times the
    real-time factor, or `source()` (ns) if the transport gives one (rclpy: the newest /clock).
    Without a common start (`common_start` False: a node started by hand) each input's first
    message sets the offset between its producer's clock and ours."""

    name = "realtime"

    def __init__(self, tick_s: float, rtf: float = 1.0, common_start: bool = True,
                 source: Callable[[], int] | None = None):
        self.tick_s, self.rtf, self.common_start, self.source = tick_s, rtf, common_start, source
        self.t0_mono: float | None = None

    def start(self, t0_mono: float, rtf: float) -> None:
        self.t0_mono, self.rtf = t0_mono, rtf

    def now_ns(self) -> int:
        if self.source is not None:
            return self.source()
        return 0 if self.t0_mono is None else int((time.monotonic() - self.t0_mono) * self.rtf * 1e9)

    def admitted(self, inbox: Inbox, stamp: int) -> None:
        pass

    def window(self, inbox: Inbox, stale_s: float | None) -> tuple[int, int | None, int | None, int | None]:
        tick_ns = stamp_ns_at(1, self.tick_s)
        margin = round(REALTIME_LATENCY_MARGIN_S * self.rtf * 1e9)
        window = None if stale_s is None else max(round(stale_s * 1e9), (inbox.producer_period + 1) * tick_ns) + margin
        lead = tick_ns + STAMP_TOL_NS
        now = self.now_ns()
        if self.source is not None:  # e.g. the newest /clock (best effort: it may lag or drop)
            lead += margin
        elif not self.common_start:
            # started by hand: the producer's clock is offset from ours by an unknown start
            # difference, learnt from its first message (and latency may vary by the margin)
            if inbox.clock_offset_ns is None:
                return now, None, window, None
            now += inbox.clock_offset_ns
            lead += margin
        return now, lead, window, None


Clock = SyncClock | RealtimeClock


class Inputs:
    """The inputs of one bound node: trust, decoding, stamp admission, the ordered queues,
    the sync barrier's owed stamps, delivery to the node and the inputs' report."""

    def __init__(self, node: Node, schedule: Schedule, clock: Clock, run_id: str | None = None):
        self.node, self.schedule, self.clock = node, schedule, clock
        self.run_id = schedule.run_id if run_id is None else run_id
        self.on_warning: Callable[[str], None] | None = None  # the first message of a foreign writer
        self.where = ""  # e.g. " (domain 71)", for that warning
        name = node.name
        in_run = any(s.name == name for s in schedule.nodes)
        self.inboxes: dict[str, Inbox] = {}
        for port in node.inputs:
            upstream = schedule.is_upstream(name, port.topic) if in_run else None
            periods = [p.period_ticks for p in schedule.producers(port.topic)]
            self.inboxes[port.topic] = Inbox(
                port, upstream, barrier=upstream is not None and port.qos == "data",
                owed_rule=schedule.owed_rule(name, port.topic) if in_run else (),
                producer_period=max(periods, default=1), wire=schedule.wire(port.topic))
        # barrier inputs first: the node's time then covers all they hold when the sporadic
        # inputs' stamps are checked against it
        self.take_order = sorted(self.inboxes.values(), key=lambda ib: not ib.barrier)

    # -- a sample arrives -------------------------------------------------------------------
    def offer(self, inbox: Inbox, data: bytes | Any, writer_run: str | None = None, writer: str = "unknown",
              source_ns: int | None = None, now_wall_ns: int | None = None, trusted: bool | None = None) -> bool:
        """One sample from the wire (CDR bytes) for `inbox`, with the run id its writer
        announced (`trusted` True: the transport vouches for it); whether it was queued."""
        inbox.taken += 1
        if not (trusted if trusted is not None else trusted_run(writer_run, self.run_id)):
            self._foreign(inbox, writer, writer_run)
            return False
        try:
            msg = m.deserialize(data, inbox.port.msg_type) if isinstance(data, bytes | bytearray | memoryview) \
                else data  # a message already decoded (tests, an in-process endpoint)
            stamp = m.stamp_ns(msg)
        except Exception as err:  # undecodable bytes: a rejected input, never a crash
            self.node.reject(inbox.topic, "invalid", f"undecodable: {err}")
            return False
        if not self.admit(inbox, stamp):
            return False
        buf = inbox.buffer
        if buf and stamp < buf[-1][0]:  # rare: keep the queue in stamp order
            i = len(buf)
            while i > 0 and buf[i - 1][0] > stamp:
                i -= 1
            buf.insert(i, (stamp, msg))
        else:
            buf.append((stamp, msg))
        if stamp > inbox.newest_ns:
            inbox.newest_ns = stamp
            self.clock.admitted(inbox, stamp)
        if source_ns is not None:
            inbox.latency_ms.append(((time.time_ns() if now_wall_ns is None else now_wall_ns) - source_ns) * 1e-6)
        return True

    def admit(self, inbox: Inbox, stamp: int) -> bool:
        """The stamp rule (nodes.base.stamp_problem) at the clock's time."""
        now, lead, window, stale_ref = self.clock.window(inbox, self.node.stale_after_s)
        if lead is None:  # realtime by hand: the first message sets the producer's offset
            inbox.clock_offset_ns = stamp - now
            self.node.stamp_offsets_ns[inbox.topic] = inbox.clock_offset_ns  # for the staleness check
            return True
        if inbox.clock_offset_ns is not None and stamp > now + lead:
            if self._relearn(inbox, stamp, now - inbox.clock_offset_ns, window):
                return True
        else:
            inbox.future_since_ns = None
        return self.node.admit_stamp(inbox.topic, stamp, now, lead, window, stale_ref)

    def _relearn(self, inbox: Inbox, stamp: int, own_ns: int, window: int | None) -> bool:
        """By hand, a sample 'from the future': our offset to its producer is wrong (its first
        message came late, or the clocks drifted apart). Once every sample has been so for
        the staleness window (a producer cannot really be ahead), the offset is learnt
        again from this one, as from a first message; otherwise the input would stay stale
        for the rest of the run (issue 14 item 6). Never for 'stale': a producer that lags is
        really stale."""
        if inbox.future_since_ns is None:
            inbox.future_since_ns = own_ns
        if window is None or own_ns - inbox.future_since_ns < window:
            return False
        inbox.clock_offset_ns = stamp - own_ns
        inbox.future_since_ns = None
        inbox.offset_relearnt += 1
        if self.on_warning is not None:
            self.on_warning(f"{self.node.name}: {inbox.wire}: every sample ahead of this node's clock for "
                            f"{window * 1e-9:.2f} s: the producer's clock offset learnt again")
        return True

    def _foreign(self, inbox: Inbox, writer: str, run: str | None) -> None:
        inbox.foreign += 1
        first = writer not in inbox.foreign_writers
        if first and len(inbox.foreign_writers) < FOREIGN_WRITERS_KEPT:
            inbox.foreign_writers[writer] = run
        self.node.reject(inbox.topic, "foreign", f"writer {writer} announces run {run!r}, this run is {self.run_id!r}")
        if first and self.on_warning is not None:
            self.on_warning(f"{self.node.name}: messages on {inbox.wire}{self.where} from a writer outside this "
                            f"run (writer {writer}, run {run!r}; this run {self.run_id!r}): rejected and counted")

    # -- the sync barrier -------------------------------------------------------------------
    def owed(self, k: int) -> list[tuple[Inbox, int]]:
        """The barrier inputs and the stamp (ns) each is owed at tick k (schedule.owed_tick_by_rule)."""
        out = []
        for ib in self.inboxes.values():
            if ib.barrier:
                j = owed_tick_by_rule(ib.owed_rule, k)
                if j is not None:
                    out.append((ib, stamp_ns_at(j, self.schedule.tick_s)))
        return out

    @staticmethod
    def missing(owed: list[tuple[Inbox, int]]) -> list[tuple[Inbox, int]]:
        """Those of `owed` whose message has not been admitted yet."""
        return [(ib, ns) for ib, ns in owed if ib.newest_ns < ns - STAMP_TOL_NS]

    # -- delivery ---------------------------------------------------------------------------
    def deliver(self, k: int | None) -> None:
        """Hand queued samples to Node.receive, oldest first: sync (k given) those stamped
        <= t_k from producers before this node, < t_k from those after it, all from producers
        outside the run; realtime (k None) all of them."""
        t_ns = None if k is None else stamp_ns_at(k, self.schedule.tick_s)
        receive = self.node.receive
        for ib in self.inboxes.values():
            buf = ib.buffer
            if not buf:
                continue
            if t_ns is None or ib.upstream is None:
                cutoff = None
            elif ib.upstream:
                cutoff = t_ns + STAMP_TOL_NS
            else:
                cutoff = t_ns - STAMP_TOL_NS
            while buf and (cutoff is None or buf[0][0] <= cutoff):
                receive(ib.topic, buf.popleft()[1])

    # -- the report -------------------------------------------------------------------------
    def report(self) -> dict[str, Any]:
        """The inputs' part of a node's report (both transports' metrics.json entries)."""
        stats = self.node.stats
        return {
            "taken": {t: ib.taken for t, ib in self.inboxes.items()},
            "latency_ms": {t: summary(ib.latency_ms) for t, ib in self.inboxes.items()},
            "rejected": {t: s.rejected for t, s in stats.items()},
            "rejected_by_reason": {t: dict(s.by_reason) for t, s in stats.items() if s.by_reason},
            "foreign": {t: ib.foreign for t, ib in self.inboxes.items() if ib.foreign},
            "foreign_writers": {t: ib.foreign_writers for t, ib in self.inboxes.items() if ib.foreign_writers},
            "stale_steps": {t: s.stale_steps for t, s in stats.items()},
            **({"clock_offset_relearnt": {t: ib.offset_relearnt for t, ib in self.inboxes.items()
                                          if ib.offset_relearnt}}
               if any(ib.offset_relearnt for ib in self.inboxes.values()) else {}),
            "run_id": self.run_id, "namespace": self.schedule.namespace,
        }


def make_clock(clock: str, tick_s: float, rtf: float = 1.0, source: Callable[[], int] | None = None) -> Clock:
    """The clock object of a clock name."""
    if clock == "sync":
        return SyncClock(tick_s)
    if clock == "realtime":
        return RealtimeClock(tick_s, rtf, source=source)
    raise ValueError(f"unknown clock '{clock}'; choose sync or realtime")
