"""One node in one process on DDS: its readers and writers (the endpoints), the sync barrier's
waiting on DDS wait-sets, the realtime timer's primitives, and the DDS-only part of what it
measured. The rules between the wire and the node (trust, stamp admission, the ordered queue,
delivery, the inputs' report) are transport/binding.py's, the same for rclpy; this module takes
samples from readers with their writer's announced run id and hands them there.
Publish->receive latency is the DDS source timestamp of a sample against the wall clock when
this process takes it.
"""

from __future__ import annotations

import contextlib
import logging
import resource
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cyclonedds.core import GuardCondition

from ... import messages as m
from ...nodes.base import Node, Port
from ...stats import Samples, summary
from .. import diagnostics
from ..binding import STAMP_TOL_NS, Inbox, Inputs, RealtimeClock, make_clock
from ..realtime import GcPolicy
from ..schedule import Schedule
from ..timeouts import SYNC_INPUT_TIMEOUT_S
from .participant import RawReader, RawWriter, RosParticipant

log = logging.getLogger("vshp_ros.dds")

#: reader history in sync mode: the barrier must not lose a sample while the node steps
SYNC_READER_DEPTH = 1000
#: realtime: /diagnostics goes out in idle time only, when the next step is this far away
DIAGNOSTICS_MIN_IDLE_S = 0.003

__all__ = ["STAMP_TOL_NS", "NodeRunner", "SyncTimeoutsExceeded"]


class SyncTimeoutsExceeded(RuntimeError):
    """More sync timeouts than the run allows (dds_transport.max_sync_timeouts)."""


@dataclass
class InputChannel:
    """An input's DDS endpoint: its reader, beside its binding.Inbox."""

    inbox: Inbox
    reader: RawReader
    # (producer's place in the dataflow order, topic's place in its publish order) if one
    # node of the run produces it: with the owed stamp, when it comes in the sync sequence
    wake_key: tuple[int, int] | None = None

    @property
    def port(self) -> Port:
        return self.inbox.port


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
    """Binds a Node to a RosParticipant through the binding core (transport/binding.py). Call
    `setup()`, `wait_discovery()`, then a clock of clocks.py drives `barrier()`, `deliver()`
    and `step()`."""

    def __init__(self, node: Node, schedule: Schedule, clock: str = "sync",
                 participant: RosParticipant | None = None, expect_recorder: bool = False,
                 sync_timeout_s: float = SYNC_INPUT_TIMEOUT_S, max_sync_timeouts: int | None = None):
        self.time = make_clock(clock, schedule.tick_s)  # the clock object: owns the node's time
        self.node, self.schedule, self.clock = node, schedule, clock
        node.set_clock(clock)
        self.tick_s = schedule.tick_s
        self.run_id = schedule.run_id
        node_ns = "/" if schedule.namespace == "/vshp" else schedule.namespace
        self.participant = participant or RosParticipant(node.name, node_ns, run_id=self.run_id)
        self.core = Inputs(node, schedule, self.time)
        self.core.where = f" (domain {self.participant.domain_id})"
        self.expect_recorder = expect_recorder
        self.sync_timeout_s = sync_timeout_s
        self.max_sync_timeouts = max_sync_timeouts
        self.sync_timeouts = 0
        self.on_warning: Callable[[str], None] | None = None  # each loud warning (sync timeouts)
        self.inputs: list[InputChannel] = []
        self._drain_order: list[InputChannel] = []  # set by setup()
        self.outputs: dict[str, OutputChannel] = {}
        self.stop_event = threading.Event()
        self.guard = GuardCondition(self.participant.dp)
        self.participant.waitset.attach(self.guard)
        self.steps = 0
        self.start_writer: Any = None  # realtime by hand, the plant: the run's start (start.py)
        self.last_tick: int | None = None
        self.completed = False
        self.wait_s = 0.0
        self.waits = 0
        self.wakeups = 0  # sync: waitset wake-ups (or timeouts) inside the barrier
        self.missed_deadlines = 0
        self.skipped_ticks = 0
        self.missed_at: list[tuple[int, float, str]] = []  # (tick, ms from due to end of step, cause), first 50
        self.miss_causes: dict[str, int] = {}  # realtime.MISS_CAUSES -> missed deadlines
        self.gc: GcPolicy | None = None  # the process's collector policy (node_main sets it)
        self.diagnostics = diagnostics.Reporter(node.name)  # /diagnostics, about 1 Hz (wall clock)
        self._diag_due = diagnostics.Periodic()
        self._diag_writer: RawWriter | None = None
        self.diagnostics_sent = 0
        self.joined_at_tick: int | None = None  # realtime: a restarted node's first tick (clocks.py)
        self.lateness_ms = Samples()
        self.on_step: Callable[[int], None] | None = None
        self._armed: set[int] = set()  # id() of the inputs whose reader is attached to the waitset (sync)

    @property
    def on_warning(self) -> Callable[[str], None] | None:
        return self._on_warning

    @on_warning.setter
    def on_warning(self, fn: Callable[[str], None] | None) -> None:
        self._on_warning = fn
        self.core.on_warning = fn

    @property
    def common_start(self) -> bool:
        """Realtime: every node of the run got the same t0 (the launcher's GO); a node started
        by hand on its own clock (--control none) takes the first message of each input as it
        comes and checks the later ones against its clock plus the offset that showed."""
        return not isinstance(self.time, RealtimeClock) or self.time.common_start

    @common_start.setter
    def common_start(self, value: bool) -> None:
        if isinstance(self.time, RealtimeClock):
            self.time.common_start = value

    # -- setup ------------------------------------------------------------------------------
    def setup(self) -> None:
        name = self.node.name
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
            # sync: a reader wakes this process only while the barrier waits for it (arm())
            reader = self.participant.reader(wire(port.topic), port.msg_type, port.qos, depth=depth,
                                             wait=not sync)
            self.inputs.append(InputChannel(self.core.inboxes[port.topic], reader))
            if not sync:  # attached for good (see participant.reader)
                self._armed.add(id(self.inputs[-1]))
        # topics another node waits for go out first, those only the recorder reads last
        self._regular_order = self.schedule.publish_order(
            name, [(p.topic, p.msg_type, p.qos) for p in self.node.outputs])
        by_inbox = {id(ch.inbox): ch for ch in self.inputs}
        self._drain_order = [by_inbox[id(ib)] for ib in self.core.take_order]
        self._set_wake_keys()
        self._diag_writer = self.participant.writer(diagnostics.TOPIC, diagnostics.TYPE, diagnostics.QOS)
        self.participant.announce()
        self._warm_up()

    def _set_wake_keys(self) -> None:
        """Each barrier input's wake_key, when one node of the run produces it (see _arm)."""
        for ch in self.inputs:
            producers = self.schedule.producers(ch.port.topic)
            if ch.inbox.barrier and len(producers) == 1:
                order = self.schedule.publish_order(producers[0].name)
                if ch.port.topic in order:
                    ch.wake_key = (producers[0].order, order.index(ch.port.topic))

    def _warm_up(self) -> None:
        """Build rosbags' (de)serializers of every type now, not inside the first steps."""
        for port in (*self.node.inputs, *self.node.outputs):
            msg = m.clock(0.0) if port.msg_type == m.CLOCK else m.make(port.msg_type, 0.0)
            m.stamp_ns(m.deserialize(m.serialize(msg), port.msg_type))
        m.serialize(self.diagnostics.message(0.0, self._diagnostics_report()))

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

    def gc_ms(self) -> float:
        """Milliseconds spent in garbage collection so far (0 without a GcPolicy)."""
        return 0.0 if self.gc is None else self.gc.total_ms

    # -- idle time: garbage collection and /diagnostics ---------------------------------------
    def idle(self, next_step: float | None) -> None:
        """Between steps, the next one due at monotonic time `next_step` (None: sync, no
        deadline): collect garbage if due (realtime.GcPolicy), then publish /diagnostics
        once a second if there is still time."""
        if self.gc is not None and next_step is not None:
            self.gc.idle(next_step - time.monotonic())
        now = time.monotonic()
        if next_step is not None and next_step - now < DIAGNOSTICS_MIN_IDLE_S:
            return
        if self._diag_writer is not None and self._diag_due.due(now):
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """One DiagnosticArray (transport/diagnostics.py) stamped with the node's last tick."""
        t = (self.last_tick or 0) * self.tick_s
        self._diag_writer.publish(self.diagnostics.message(t, self._diagnostics_report(), self.node))
        self.diagnostics_sent += 1

    def _diagnostics_report(self) -> dict[str, Any]:
        """The cheap part of report() that /diagnostics reads (no percentiles of whole runs)."""
        rep: dict[str, Any] = {"clock": self.clock, "steps": self.steps, "diagnostics": self.node.diagnostics()}
        if self.clock == "sync":
            rep["sync"] = {"timeouts": self.sync_timeouts}
        else:
            rep["realtime"] = {"missed_deadlines": self.missed_deadlines, "skipped_ticks": self.skipped_ticks,
                               "miss_causes": self.miss_causes}
        return rep

    # -- stopping ---------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Safe from any thread: the clock loop ends at the next wake-up."""
        self.stop_event.set()
        with contextlib.suppress(Exception):  # the participant may be gone already
            self.guard.set(True)

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    # -- inputs: the endpoint's take, then the binding core ------------------------------------
    def drain(self) -> int:
        """Take every waiting sample and offer it to the binding core (trust, stamp
        admission, ordered queue); how many were taken."""
        n = 0
        offer = self.core.offer
        for ch in self._drain_order:
            samples = ch.reader.take_cdr()
            if not samples:
                continue
            now_ns = time.time_ns()
            reader = ch.reader
            for data, info in samples:
                run = reader.writer_run(info)
                offer(ch.inbox, data, run, reader.writer_guids.get(info.publication_handle, "unknown"),
                      info.source_timestamp, now_ns)
            n += len(samples)
        return n

    def now_ns(self) -> int:
        """The node's time for the stamp checks (the clock object's, binding.py)."""
        return self.time.now_ns()

    def wait(self, timeout_s: float) -> None:
        """Block until a sample (or a stop request) arrives, at most `timeout_s`."""
        if timeout_s > 0:
            self.participant.wait(timeout_s)

    def owed(self, k: int) -> list[tuple[InputChannel, int]]:
        """The barrier inputs and the stamp (ns) each is owed at tick k (schedule.owed_tick_by_rule)."""
        by_inbox = {id(ch.inbox): ch for ch in self.inputs}
        return [(by_inbox[id(ib)], ns) for ib, ns in self.core.owed(k)]

    def barrier(self, k: int) -> bool:
        """Sync clock: wait until every input holds the message its producer owes at tick k
        (with a timeout per tick; a miss is counted, logged, and the node steps anyway)."""
        self.time.at(k)
        owed = self.owed(k)
        self.drain()
        missing = [(ch, ns) for ch, ns in owed if ch.inbox.newest_ns < ns - STAMP_TOL_NS]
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
                    ch.inbox.timeouts += 1
                    self.sync_timeouts += 1
                    text = (f"{self.node.name}: sync timeout at tick {k}: no {ch.inbox.wire} stamped "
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
            missing = [(ch, ns) for ch, ns in missing if ch.inbox.newest_ns < ns - STAMP_TOL_NS]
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
        """Hand queued samples to the node (binding.Inputs.deliver: sync k, realtime None)."""
        self.core.deliver(k)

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
        """Wait until every reliable reader acknowledged what this node wrote (its outputs
        and /diagnostics)."""
        writers = [(ch.port.topic, ch.writer) for ch in self.outputs.values() if ch.port.qos != "clock"]
        if self._diag_writer is not None:
            writers.append((diagnostics.TOPIC, self._diag_writer))
        for topic, writer in writers:
            try:
                writer.wait_for_acks(timeout_s)
            except Exception as err:  # the reader may be gone: the flush is best effort
                log.debug("%s: wait_for_acks on %s: %s", self.node.name, topic, err)

    def close(self) -> None:
        self.participant.close()

    # -- report -----------------------------------------------------------------------------
    def report(self) -> dict[str, Any]:
        rep: dict[str, Any] = {
            "node": self.node.name, "clock": self.clock, "completed": self.completed,
            "steps": self.steps, "last_tick": self.last_tick,
            "period_ticks": self.node.period_ticks,
            "step_time_ms": summary(self.node.step_times_ms),
            "sent": {**{t: ch.writer.sent for t, ch in self.outputs.items()},
                     diagnostics.TOPIC: self.diagnostics_sent},
            **self.core.report(),
            "diagnostics": self.node.diagnostics(),
            "cpu_s": _cpu_s(),
            "cpu": _cpu_split(),
        }
        if self.gc is not None:
            rep["gc"] = self.gc.report()
        if self.clock == "sync":
            rep["sync"] = {"waits": self.waits, "wakeups": self.wakeups, "wait_s": self.wait_s,
                           "timeouts": sum(ch.inbox.timeouts for ch in self.inputs),
                           "timeouts_by_topic": {ch.port.topic: ch.inbox.timeouts for ch in self.inputs
                                                 if ch.inbox.timeouts},
                           "timeout_s": self.sync_timeout_s}
        else:
            rep["realtime"] = {"missed_deadlines": self.missed_deadlines, "skipped_ticks": self.skipped_ticks,
                               "missed_at": self.missed_at, "miss_causes": self.miss_causes,
                               "start_lateness_ms": summary(self.lateness_ms)}
            if self.joined_at_tick is not None:
                rep["realtime"]["joined_at_tick"] = self.joined_at_tick
        return rep
