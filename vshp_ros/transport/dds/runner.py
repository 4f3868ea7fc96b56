"""One node in one process on DDS: its readers and writers, the sync barrier's and the
realtime timer's primitives, and what it measured (the report that lands in metrics.json).

Every sample taken from a reader is checked before it is queued (nodes/base.py names the
reasons): its writer must announce this run's id (else "foreign"), its stamp must lie within
one tick (realtime) or one producer period plus a tick (sync) of the node's time (else
"future") and not before the staleness window (else "stale"). Admitted samples are queued in
stamp order, so nothing queues in front of good data; `Node.receive` then rejects NaN, Inf,
out-of-limit and out-of-order ones (counted and logged at most once a second, the last good
one kept); `Node.tick` steps with the newest valid inputs and marks stale ones, which makes
the node take its safe behaviour. Publish->receive latency is the DDS source timestamp of a
sample against the wall clock when this process takes it.
"""

from __future__ import annotations

import contextlib
import logging
import resource
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from cyclonedds.core import GuardCondition

from ... import messages as m
from ...nodes.base import Node, Port
from ...stats import Samples, summary
from ..schedule import OwedRule, Schedule, owed_tick_by_rule, stamp_ns_at, trusted_run
from ..timeouts import SYNC_INPUT_TIMEOUT_S
from .participant import RawReader, RawWriter, RosParticipant

log = logging.getLogger("vshp_ros.dds")

#: stamps closer than this count as equal (ticks are 10 ms apart)
STAMP_TOL_NS = 1000
#: reader history in sync mode: the barrier must not lose a sample while the node steps
SYNC_READER_DEPTH = 1000
#: realtime clock: a stamp may be this much (sim seconds, times the rtf) older than the
#: staleness window allows, for delivery latency
REALTIME_LATENCY_MARGIN_S = 0.1


class SyncTimeoutsExceeded(RuntimeError):
    """More sync timeouts than the run allows (dds_transport.max_sync_timeouts)."""


@dataclass
class InputChannel:
    port: Port
    reader: RawReader
    upstream: bool | None  # producers before this node / after it / none in the run
    barrier: bool  # the sync clock waits for it (data QoS with a producer in the run)
    buffer: deque = field(default_factory=deque)  # (stamp_ns, msg), not yet delivered
    newest_ns: int = -(1 << 62)  # nothing yet
    taken: int = 0
    # (producer's place in the dataflow order, topic's place in its publish order) if one
    # node of the run produces it: with the owed stamp, when it comes in the sync sequence
    wake_key: tuple[int, int] | None = None
    latency_ms: Samples = field(default_factory=Samples)
    timeouts: int = 0
    wire: str = ""  # the topic's name on the wire (namespace applied)
    producer_period: int = 1  # ticks, the longest of its producers in the run (1 if none)
    foreign: int = 0  # samples from writers outside the run
    foreign_writers: dict = field(default_factory=dict)  # writer GUID -> announced run id
    clock_offset_ns: int | None = None  # realtime without a common start: producer's - ours
    owed_rule: OwedRule = ()  # per producer: (period_ticks, 0 before me / 1 after); schedule.owed_rule


@dataclass
class OutputChannel:
    port: Port
    writer: RawWriter


def _cpu_s() -> float:
    """CPU seconds (user + system) this process used so far."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _cpu_split() -> dict[str, float]:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return {"user": ru.ru_utime, "system": ru.ru_stime, "voluntary_switches": ru.ru_nvcsw,
            "involuntary_switches": ru.ru_nivcsw}


class NodeRunner:
    """Binds a Node to a RosParticipant. Call `setup()`, `wait_discovery()`, then a clock of
    clocks.py drives `barrier()`, `deliver()` and `step()`."""

    def __init__(self, node: Node, schedule: Schedule, clock: str = "sync",
                 participant: RosParticipant | None = None, expect_recorder: bool = False,
                 sync_timeout_s: float = SYNC_INPUT_TIMEOUT_S, max_sync_timeouts: int | None = None):
        if clock not in ("sync", "realtime"):
            raise ValueError(f"unknown clock '{clock}'; choose sync or realtime")
        self.node, self.schedule, self.clock = node, schedule, clock
        node.set_clock(clock)
        self.tick_s = schedule.tick_s
        self.run_id = schedule.run_id
        node_ns = "/" if schedule.namespace == "/vshp" else schedule.namespace
        self.participant = participant or RosParticipant(node.name, node_ns, run_id=self.run_id)
        self.expect_recorder = expect_recorder
        self.sync_timeout_s = sync_timeout_s
        self.max_sync_timeouts = max_sync_timeouts
        self.sync_timeouts = 0
        self.on_warning: Callable[[str], None] | None = None  # each loud warning (sync timeouts)
        self.now_k = 0  # sync: the tick being worked on
        self._sync_now_ns = 0  # sync: the newest admitted stamp of a barrier input (or t_now_k)
        self.t0_mono: float | None = None  # realtime: time.monotonic() of t = 0 (clocks.run_realtime)
        self.rtf = 1.0
        #: realtime: every node of the run got the same t0 (the launcher's GO); a node started
        #: by hand on its own clock (--control none) takes the first message of each input as
        #: it comes and checks the later ones against its clock plus the offset that showed
        self.common_start = True
        self.inputs: list[InputChannel] = []
        self._drain_order: list[InputChannel] = []  # set by setup()
        self.outputs: dict[str, OutputChannel] = {}
        self.stop_event = threading.Event()
        self.guard = GuardCondition(self.participant.dp)
        self.participant.waitset.attach(self.guard)
        self.steps = 0
        self.last_tick: int | None = None
        self.completed = False
        self.wait_s = 0.0
        self.waits = 0
        self.wakeups = 0  # sync: waitset wake-ups (or timeouts) inside the barrier
        self.missed_deadlines = 0
        self.skipped_ticks = 0
        self.missed_at: list[tuple[int, float]] = []  # (tick, ms from due to end of step), the first 50
        self.lateness_ms = Samples()
        self.on_step: Callable[[int], None] | None = None
        self._armed: set[int] = set()  # id() of the inputs whose reader is attached to the waitset (sync)

    # -- setup ------------------------------------------------------------------------------
    def setup(self) -> None:
        name = self.node.name
        in_run = any(s.name == name for s in self.schedule.nodes)
        depth = SYNC_READER_DEPTH if self.clock == "sync" else None
        wire = self.schedule.wire
        # sync: writers keep every sample until each reliable reader (the recorder too) has
        # it, and wait up to the sync timeout for a slow one instead of dropping samples
        sync = self.clock == "sync"
        for port in self.node.outputs:
            self.outputs[port.topic] = OutputChannel(port, self.participant.writer(
                wire(port.topic), port.msg_type, port.qos, keep_all=sync,
                blocking_s=self.sync_timeout_s if sync else None, reliable=True if sync else None))
        for port in self.node.inputs:
            upstream = self.schedule.is_upstream(name, port.topic) if in_run else None
            # sync: a reader wakes this process only while the barrier waits for it (arm())
            reader = self.participant.reader(wire(port.topic), port.msg_type, port.qos, depth=depth,
                                             wait=self.clock != "sync")
            me = self.schedule.spec(name) if in_run else None
            rule = self.schedule.owed_rule(name, port.topic) if me else ()
            periods = [p.period_ticks for p in self.schedule.producers(port.topic)]
            self.inputs.append(InputChannel(port, reader, upstream,
                                            barrier=upstream is not None and port.qos == "data", owed_rule=rule,
                                            wire=wire(port.topic), producer_period=max(periods, default=1)))
            if self.clock != "sync":  # attached for good (see participant.reader)
                self._armed.add(id(self.inputs[-1]))
        # topics another node waits for go out first, those only the recorder reads last
        self._regular_order = self.schedule.publish_order(
            name, [(p.topic, p.msg_type, p.qos) for p in self.node.outputs])
        # barrier inputs first: the node's time (now_ns) then covers all they hold when the
        # sporadic inputs' stamps are checked against it
        self._drain_order = sorted(self.inputs, key=lambda ch: not ch.barrier)
        self._set_wake_keys()
        self.participant.announce()
        self._warm_up()

    def _set_wake_keys(self) -> None:
        """Each barrier input's wake_key, when one node of the run produces it (see _arm)."""
        for ch in self.inputs:
            producers = self.schedule.producers(ch.port.topic)
            if ch.barrier and len(producers) == 1:
                order = self.schedule.publish_order(producers[0].name)
                if ch.port.topic in order:
                    ch.wake_key = (producers[0].order, order.index(ch.port.topic))

    def _warm_up(self) -> None:
        """Build rosbags' (de)serializers of every type now, not inside the first steps."""
        for port in (*self.node.inputs, *self.node.outputs):
            msg = m.clock(0.0) if port.msg_type == m.CLOCK else m.make(port.msg_type, 0.0)
            m.stamp_ns(m.deserialize(m.serialize(msg), port.msg_type))

    def expected_matches(self) -> dict[Any, int]:
        """Peers each endpoint must see before tick 0: every consumer (and the recorder) of
        each output, every producer of each input."""
        name = self.node.name
        expected: dict[Any, int] = {}
        for topic, ch in self.outputs.items():
            n = sum(1 for s in self.schedule.consumers(topic) if s.name != name) + int(self.expect_recorder)
            if n:
                expected[ch.writer] = n
        for ch in self.inputs:
            n = sum(1 for s in self.schedule.producers(ch.port.topic) if s.name != name)
            if n:
                expected[ch.reader] = n
        return expected

    def wait_discovery(self, timeout_s: float) -> list[str]:
        """Wait until all expected peers matched; what is still missing after the timeout."""
        deadline = time.monotonic() + timeout_s
        expected = self.expected_matches()
        while True:
            short = self.participant.wait_matched(expected, 0.0)
            if not short or time.monotonic() >= deadline or self.stop_event.is_set():
                return short
            time.sleep(0.01)

    # -- stopping ---------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Safe from any thread: the clock loop ends at the next wake-up."""
        self.stop_event.set()
        with contextlib.suppress(Exception):  # the participant may be gone already
            self.guard.set(True)

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    # -- inputs -----------------------------------------------------------------------------
    def drain(self) -> int:
        """Take every waiting sample; queue (in stamp order) those that pass the checks of
        `_admit`; how many were taken."""
        n = 0
        for ch in self._drain_order:
            samples = ch.reader.take_cdr()
            if not samples:
                continue
            now_ns = time.time_ns()
            topic = ch.port.topic
            for data, info in samples:
                run = ch.reader.writer_run(info)
                if not trusted_run(run, self.run_id):
                    self._foreign(ch, info, run)
                    continue
                try:
                    msg = m.deserialize(data, ch.port.msg_type)
                    stamp = m.stamp_ns(msg)
                except Exception as err:
                    self.node.reject(topic, "invalid", f"undecodable: {err}")
                    continue
                if not self._admit(ch, stamp):
                    continue
                buf = ch.buffer
                if buf and stamp < buf[-1][0]:  # rare: keep the queue in stamp order
                    i = len(buf)
                    while i > 0 and buf[i - 1][0] > stamp:
                        i -= 1
                    buf.insert(i, (stamp, msg))
                else:
                    buf.append((stamp, msg))
                if stamp > ch.newest_ns:
                    ch.newest_ns = stamp
                    if ch.barrier and stamp > self._sync_now_ns:
                        self._sync_now_ns = stamp
                ch.latency_ms.append((now_ns - info.source_timestamp) * 1e-6)
            ch.taken += len(samples)
            n += len(samples)
        return n

    def _foreign(self, ch: InputChannel, info: Any, run: str | None) -> None:
        ch.foreign += 1
        guid = ch.reader.writer_guids.get(info.publication_handle, "unknown")
        first = guid not in ch.foreign_writers
        if first and len(ch.foreign_writers) < 20:
            ch.foreign_writers[guid] = run
        self.node.reject(ch.port.topic, "foreign",
                         f"writer {guid} announces run {run!r}, this run is {self.run_id!r}")
        if first and self.on_warning is not None:
            self.on_warning(f"{self.node.name}: messages on {ch.wire} (domain {self.participant.domain_id}) from a "
                            f"writer outside this run (writer {guid}, run {run!r}; this run {self.run_id!r}): "
                            "rejected and counted")

    def now_ns(self) -> int:
        """The node's time for the stamp checks: sync, the newest stamp admitted on a barrier
        input or the tick being worked on; realtime, the wall clock since t0 times the rtf
        (without a common start, each input adds the offset its first message showed)."""
        if self.clock == "sync":
            return max(self._sync_now_ns, stamp_ns_at(self.now_k, self.tick_s))
        return 0 if self.t0_mono is None else int((time.monotonic() - self.t0_mono) * self.rtf * 1e9)

    def _admit(self, ch: InputChannel, stamp: int) -> bool:
        """The stamp rule (nodes.base.stamp_problem): at most one tick (sync: the producer's
        period plus one tick, as far as the sequence lets a producer run ahead) after the
        node's time, and not before the staleness window (at least the producer's period
        plus one tick). Sync: 'stale' counts from the tick the node is at (a node that lags
        its producers still takes their older messages), 'future' from the newest stamp of
        its input sequence."""
        tick_ns = stamp_ns_at(1, self.tick_s)
        stale_s = self.node.stale_after_s
        window = None if stale_s is None else max(round(stale_s * 1e9), (ch.producer_period + 1) * tick_ns)
        if self.clock == "sync":
            lead = (ch.producer_period + 1) * tick_ns + STAMP_TOL_NS
        else:
            lead = tick_ns + STAMP_TOL_NS
            if window is not None:
                window += round(REALTIME_LATENCY_MARGIN_S * self.rtf * 1e9)
        stale_ref = stamp_ns_at(self.now_k, self.tick_s) if self.clock == "sync" else None
        now = self.now_ns()
        if self.clock == "realtime" and not self.common_start:
            # started by hand: the producer's clock is offset from ours by an unknown start
            # difference, learnt from its first message (and latency may vary by the margin)
            if ch.clock_offset_ns is None:
                ch.clock_offset_ns = stamp - now
                return True
            now += ch.clock_offset_ns
            lead += round(REALTIME_LATENCY_MARGIN_S * self.rtf * 1e9)
        return self.node.admit_stamp(ch.port.topic, stamp, now, lead, window, stale_ref)

    def wait(self, timeout_s: float) -> None:
        """Block until a sample (or a stop request) arrives, at most `timeout_s`."""
        if timeout_s > 0:
            self.participant.wait(timeout_s)

    def owed(self, k: int) -> list[tuple[InputChannel, int]]:
        """The barrier inputs and the stamp (ns) each is owed at tick k (schedule.owed_tick_by_rule)."""
        out = []
        for ch in self.inputs:
            if ch.barrier:
                owed = owed_tick_by_rule(ch.owed_rule, k)
                if owed is not None:
                    out.append((ch, stamp_ns_at(owed, self.tick_s)))
        return out

    def barrier(self, k: int) -> bool:
        """Sync clock: wait until every input holds the message its producer owes at tick k
        (with a timeout per tick; a miss is counted, logged, and the node steps anyway)."""
        self.now_k = k
        owed = self.owed(k)
        self.drain()
        missing = [(ch, ns) for ch, ns in owed if ch.newest_ns < ns - STAMP_TOL_NS]
        if not missing:
            return True
        start = time.perf_counter()
        deadline = start + self.sync_timeout_s
        self.waits += 1
        while missing and not self.stopping:
            self._arm(missing)
            left = deadline - time.perf_counter()
            if left <= 0:
                for ch, ns in missing:
                    ch.timeouts += 1
                    self.sync_timeouts += 1
                    text = (f"{self.node.name}: sync timeout at tick {k}: no {ch.wire} stamped "
                            f"{ns * 1e-9:.3f} s after {self.sync_timeout_s:.1f} s "
                            f"({self.sync_timeouts} so far)")
                    log.warning("%s", text)
                    if self.on_warning is not None:
                        self.on_warning(text)
                if self.max_sync_timeouts is not None and self.sync_timeouts > self.max_sync_timeouts:
                    raise SyncTimeoutsExceeded(
                        f"{self.sync_timeouts} sync timeouts, more than dds_transport.max_sync_timeouts = "
                        f"{self.max_sync_timeouts}: the run is no longer lockstep")
                break
            self.wait(min(left, 0.25))
            self.wakeups += 1
            self.drain()
            missing = [(ch, ns) for ch, ns in missing if ch.newest_ns < ns - STAMP_TOL_NS]
        self.wait_s += time.perf_counter() - start
        return not missing

    def _arm(self, missing: list[tuple[InputChannel, int]]) -> None:
        """Let only the reader of the missing message that comes last wake the barrier.
        In the sync sequence, messages go out in the order of their stamp, then of their
        producer's place in the dataflow order, then of the topic's place in the producer's
        publish order (wake_key): when the last one is in, the others most likely are too.
        Should one still be missing, the barrier arms it on its next round, so a wrong guess
        costs a wake-up, never a message. Samples on readers not armed are taken at the
        next drain (the sync reader history holds them). Inputs with several producers in
        the run have no wake_key and are always armed while missing."""
        want = [ch for ch, _ in missing if ch.wake_key is None]
        keyed = [(ns, ch.wake_key, i) for i, (ch, ns) in enumerate(missing) if ch.wake_key is not None]
        if keyed:
            want.append(missing[max(keyed)[2]][0])
        wanted = {id(ch) for ch in want}
        ws, armed = self.participant.waitset, self._armed
        for ch in self.inputs:
            on = id(ch) in armed
            if id(ch) in wanted:
                if not on:
                    ws.attach(ch.reader.condition)
                    armed.add(id(ch))
            elif on:
                ws.detach(ch.reader.condition)
                armed.discard(id(ch))

    def deliver(self, k: int | None) -> None:
        """Hand buffered samples to Node.receive, oldest first: in sync mode (k given) those
        stamped <= t_k from producers before this node, < t_k from those after it, all from
        producers outside the run; in realtime mode (k None) all of them."""
        t_ns = None if k is None else stamp_ns_at(k, self.tick_s)
        for ch in self.inputs:
            buf = ch.buffer
            if not buf:
                continue
            if t_ns is None or ch.upstream is None:
                cutoff = None
            elif ch.upstream:
                cutoff = t_ns + STAMP_TOL_NS
            else:
                cutoff = t_ns - STAMP_TOL_NS
            topic, receive = ch.port.topic, self.node.receive
            while buf and (cutoff is None or buf[0][0] <= cutoff):
                receive(topic, buf.popleft()[1])

    # -- outputs ----------------------------------------------------------------------------
    def step(self, k: int) -> None:
        """Step the node at tick k and publish what it returns: sporadic (latched) outputs
        first and, in sync mode, acknowledged by every reader before the regular ones go out,
        so a consumer that holds tick k's regular messages holds its sporadic ones too."""
        out = self.node.tick(k * self.tick_s)
        self.last_tick = k
        self.steps += 1
        unknown = set(out) - set(self.outputs)
        if unknown:
            raise RuntimeError(f"{self.node.name} returned messages for undeclared outputs {sorted(unknown)}")
        latched = [t for t, ch in self.outputs.items() if ch.port.qos == "latched" and t in out]
        for topic in latched:
            self._write(topic, out[topic])
        if latched and self.clock == "sync":
            for topic in latched:
                if not self.outputs[topic].writer.wait_for_acks(self.sync_timeout_s):
                    log.warning("%s: %s not acknowledged within %.1f s", self.node.name, topic,
                                self.sync_timeout_s)
        for topic in self._regular_order:
            if topic in out:
                self._write(topic, out[topic])
        if self.on_step is not None:
            self.on_step(k)

    def _write(self, topic: str, value: Any) -> None:
        writer = self.outputs[topic].writer
        for msg in value if isinstance(value, list) else (value,):
            writer.publish(msg)

    def flush(self, timeout_s: float = 5.0) -> None:
        """Wait until every reliable reader acknowledged what this node wrote."""
        for ch in self.outputs.values():
            if ch.port.qos != "clock":
                try:
                    ch.writer.wait_for_acks(timeout_s)
                except Exception as err:
                    log.debug("%s: wait_for_acks on %s: %s", self.node.name, ch.port.topic, err)

    def close(self) -> None:
        self.participant.close()

    # -- report -----------------------------------------------------------------------------
    def report(self) -> dict[str, Any]:
        rep: dict[str, Any] = {
            "node": self.node.name, "clock": self.clock, "completed": self.completed,
            "steps": self.steps, "last_tick": self.last_tick,
            "period_ticks": self.node.period_ticks,
            "step_time_ms": summary(self.node.step_times_ms),
            "sent": {t: ch.writer.sent for t, ch in self.outputs.items()},
            "taken": {ch.port.topic: ch.taken for ch in self.inputs},
            "latency_ms": {ch.port.topic: summary(ch.latency_ms) for ch in self.inputs},
            "rejected": {t: s.rejected for t, s in self.node.stats.items()},
            "rejected_by_reason": {t: dict(s.by_reason) for t, s in self.node.stats.items() if s.by_reason},
            "foreign": {ch.port.topic: ch.foreign for ch in self.inputs if ch.foreign},
            "foreign_writers": {ch.port.topic: ch.foreign_writers for ch in self.inputs if ch.foreign_writers},
            "run_id": self.run_id, "namespace": self.schedule.namespace,
            "stale_steps": {t: s.stale_steps for t, s in self.node.stats.items()},
            "diagnostics": self.node.diagnostics(),
            "cpu_s": _cpu_s(),
            "cpu": _cpu_split(),
        }
        if self.clock == "sync":
            rep["sync"] = {"waits": self.waits, "wakeups": self.wakeups, "wait_s": self.wait_s,
                           "timeouts": sum(ch.timeouts for ch in self.inputs),
                           "timeouts_by_topic": {ch.port.topic: ch.timeouts for ch in self.inputs if ch.timeouts},
                           "timeout_s": self.sync_timeout_s}
        else:
            rep["realtime"] = {"missed_deadlines": self.missed_deadlines, "skipped_ticks": self.skipped_ticks,
                               "missed_at": self.missed_at,
                               "start_lateness_ms": summary(self.lateness_ms)}
        return rep
