"""The node contract (docs/architecture.md §2).

A node has a name, a period (an integer number of base ticks), typed input and output ports,
and `step(t, inputs) -> outputs`, keeping its own state. A runtime (transport/) delivers to
`receive()` whatever arrives and calls `tick()` when the node is due; `tick()` hands `step()`
the newest *valid* message of each input (or None before the first one) and counts rejected
and stale inputs. Nodes never see how messages travel.

Input acceptance (the same rules on every transport; docs/architecture.md §4): a message is
rejected, counted per topic and per reason (REJECT_REASONS) and logged at most once a second
when it is
- "invalid": a NaN/Inf field or one outside the port's limits (`receive`, input_checks.py);
- "foreign": from a writer outside this node's run (the transport detects it, `reject`);
- "future": stamped more than the allowed lead (one tick) ahead of the node's time, or
- "stale": stamped before the node's time minus the staleness window (`admit_stamp`);
- "out_of_order": older than the newest message already accepted on that topic (`receive`):
  a late old message never replaces a newer one.

Topic names are derived here only (`topic_name`): the canonical names below live under the
default namespace /vshp; `--namespace NS` (or rclpy's `__ns`) puts them under /NS instead.
"""

from __future__ import annotations

import logging
import re
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .. import messages as m
from ..errors import InputError
from ..stats import Samples
from .input_checks import message_check

log = logging.getLogger("vshp_ros")

NS = "/vshp"

# Topic names (docs/architecture.md §3).
CLOCK = "/clock"
MEASUREMENT = f"{NS}/plant/measurement"
VOLTAGE = f"{NS}/plant/voltage"
STATE = f"{NS}/plant/state"
EVENTS = f"{NS}/plant/events"
FREQUENCY = f"{NS}/estimator/frequency"
POWER_BALANCE = f"{NS}/estimator/power_balance"
KALMAN = f"{NS}/kalman/estimate"
SETPOINTS = f"{NS}/setpoints"
MPC_DIAGNOSTICS = f"{NS}/mpc/diagnostics"
VSG_COMMAND = f"{NS}/vsg/command"
# defense in depth (issue 14): the MPC's request (the governor applies it on SETPOINTS), the
# governor's transfers and the protection's trips (ControlEvent)
MPC_SETPOINTS = f"{NS}/mpc/setpoints"
GOVERNOR_EVENTS = f"{NS}/governor/events"
PROTECTION = f"{NS}/plant/protection"

#: why an input message was not used (counted per topic and reason in metrics.json)
REJECT_REASONS = ("invalid", "foreign", "future", "stale", "out_of_order")
#: stale spells remembered per input (metrics.json "stale_spans"): the first ones
STALE_SPANS_KEPT = 20
_NS_RE = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


def normalize_namespace(namespace: str | None) -> str:
    """A ROS namespace as an absolute name ('plant2' -> '/plant2'); None or '' -> the
    default /vshp. A bad one is a ValueError naming --namespace."""
    if namespace is None or namespace.strip() in ("", "/vshp"):
        return NS
    text = namespace.strip().rstrip("/")
    text = text if text.startswith("/") else "/" + text
    if not _NS_RE.match(text):
        raise InputError(f"--namespace '{namespace}' is not a ROS namespace (tokens of letters, digits "
                         "and '_', not starting with a digit, separated by '/')")
    return text


def topic_name(topic: str, namespace: str | None = None) -> str:
    """The name on the wire of a canonical topic (/vshp/x) in `namespace` (/NS/x); /clock
    and topics outside /vshp are global and stay as they are."""
    ns = normalize_namespace(namespace)
    if ns == NS or not topic.startswith(NS + "/"):
        return topic
    return ns + topic[len(NS):]


def relative_topic(topic: str) -> str:
    """A canonical topic (/vshp/x) relative to a ROS node's namespace (x: the node in /vshp,
    the default, or in any other namespace, resolves it there); /clock stays global."""
    return topic[len(NS) + 1:] if topic.startswith(NS + "/") else topic


def canonical_topic(name: str, namespace: str | None = None) -> str:
    """The inverse of topic_name: /NS/x -> /vshp/x (other names unchanged)."""
    ns = normalize_namespace(namespace)
    if ns == NS or not name.startswith(ns + "/"):
        return name
    return NS + name[len(ns):]


def stamp_problem(stamp_ns: int, now_ns: int, lead_ns: int, window_ns: int | None,
                  stale_ref_ns: int | None = None) -> str | None:
    """'future' if a stamp is more than `lead_ns` after the receiver's time `now_ns`, 'stale'
    if it is more than `window_ns` (None: no limit) before `stale_ref_ns` (default: now_ns),
    else None."""
    if stamp_ns > now_ns + lead_ns:
        return "future"
    ref = now_ns if stale_ref_ns is None else stale_ref_ns
    if window_ns is not None and stamp_ns < ref - window_ns:
        return "stale"
    return None


@dataclass(frozen=True)
class Port:
    """A topic a node reads or writes. `limits` bounds numeric fields of inputs (a message
    outside them is rejected); `qos` is "data" (reliable, volatile, depth 10), "clock"
    (best effort, depth 1) or "latched" (reliable, transient local)."""

    topic: str
    msg_type: str
    qos: str = "data"
    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)


def _numeric_fields(msg: Any) -> list[tuple[str, Any]]:
    return [(k, v) for k, v in vars(msg).items() if k != "header" and not isinstance(v, str | bool)]


@dataclass
class InputStats:
    received: int = 0
    rejected: int = 0
    stale_steps: int = 0
    last_log_wall: float = -1e9
    by_reason: dict[str, int] = field(default_factory=dict)
    newest_ns: int | None = None  # stamp of the newest accepted message
    unlogged: int = 0  # rejections not logged yet (rate limit)
    stale_since: float | None = None  # node time its current stale spell began
    stale_spans: list = field(default_factory=list)  # [from, to] node times (to None: to the end)
    longest_stale_s: float = 0.0


class Node:
    """Base of every node. Subclasses set `name`, `period_ticks`, `inputs`, `outputs` and
    implement `step()`; `stale_after_s` (None: never) makes `tick()` report stale inputs."""

    name: str = "node"
    period_ticks: int = 1
    tick_s: float = 0.01
    inputs: tuple[Port, ...] = ()
    outputs: tuple[Port, ...] = ()
    stale_after_s: float | None = None
    #: inputs whose staleness matters (default: all)
    required_inputs: tuple[str, ...] | None = None
    #: the shared (`/**`) parameter groups (or sub-groups, `plant.rating`) the node's model reads
    shared_groups: tuple[str, ...] = ()
    #: own-section parameters a runtime may change while the node runs (`retune` applies them)
    live_parameters: tuple[str, ...] = ()

    def __init__(self) -> None:
        self._latest: dict[str, Any] = {}
        self.stats: dict[str, InputStats] = {p.topic: InputStats() for p in self.inputs}
        self._ports = {p.topic: p for p in self.inputs}
        #: per input: its port, its stats and its check (input_checks.message_check) per
        #: message class, made on first use: what `receive` needs, in one lookup
        self._inbox: dict[str, tuple[Port, InputStats, dict[type, Any]]] = {
            p.topic: (p, self.stats[p.topic], {}) for p in self.inputs}
        self.stale: set[str] = set()
        #: per input, its producer's clock minus this node's (ns), where they differ: realtime
        #: nodes without a common start (transport/binding.py learns it); staleness applies it
        self.stamp_offsets_ns: dict[str, int] = {}
        self.step_times_ms = Samples()
        self.clock = "lockstep"
        self._retunes: deque[Any] = deque()

    @classmethod
    def declared_ports(cls, settings: Any = None, scenario: Any = None) -> tuple[tuple[Port, ...], tuple[Port, ...]]:
        """(inputs, outputs) a node of this class with its own `settings`, in a run of
        `scenario`, has, known without building it: what the run's schedule is made of
        (transport/spec.py). The class attributes by default; a node whose ports depend on its
        settings or the scenario overrides this (and then sets the same ports on the instance)."""
        return cls.inputs, cls.outputs

    @property
    def period_s(self) -> float:
        return self.period_ticks * self.tick_s

    def set_clock(self, clock: str) -> None:
        """Told by the runtime before tick 0: "lockstep" (inproc), "sync" or "realtime"
        (docs/architecture.md §4). Only in realtime does wall-clock time count in a node's
        logic (deadlines); lockstep and sync give the same numbers whatever the load."""
        self.clock = clock

    # -- called by runtimes ----------------------------------------------------------------
    def receive(self, topic: str, msg: Any) -> bool:
        """Accept a message for input `topic`; reject (count, log at most once a second, keep
        the last good one) a message with NaN/Inf or out-of-range fields, or one older than
        the newest accepted on that topic."""
        entry = self._inbox.get(topic)
        if entry is None:
            return False
        port, stats, checks = entry
        check = checks.get(type(msg))
        if check is None:
            check = checks[type(msg)] = message_check(type(msg), port.limits)
        problem = check(msg)
        if problem is not None:
            self.reject(topic, "invalid", problem)
            return False
        try:  # m.stamp_ns, in line
            hdr = msg.header.stamp
            stamp = hdr.sec * 1_000_000_000 + hdr.nanosec
        except AttributeError:
            stamp = m.stamp_ns(msg)
        if stats.newest_ns is not None and stamp < stats.newest_ns:
            self.reject(topic, "out_of_order",
                        f"stamp {stamp * 1e-9:.3f} s before the newest accepted, {stats.newest_ns * 1e-9:.3f} s")
            return False
        stats.received += 1
        stats.newest_ns = stamp
        self._latest[topic] = msg
        return True

    def admit_stamp(self, topic: str, stamp_ns: int, now_ns: int, lead_ns: int,
                    window_ns: int | None, stale_ref_ns: int | None = None) -> bool:
        """Whether a message stamped `stamp_ns` may be queued for `topic` at the receiver's
        time `now_ns` (see stamp_problem); a refusal is counted and logged."""
        problem = stamp_problem(stamp_ns, now_ns, lead_ns, window_ns, stale_ref_ns)
        if problem is None:
            return True
        self.reject(topic, problem, f"stamp {stamp_ns * 1e-9:.3f} s at receiver time {now_ns * 1e-9:.3f} s")
        return False

    def reject(self, topic: str, reason: str, detail: str = "") -> None:
        """Count (per topic and reason) and log, at most once a second per topic, an input
        message that was not used."""
        if reason not in REJECT_REASONS:
            raise ValueError(f"unknown rejection reason '{reason}'")
        stats = self.stats.get(topic)
        if stats is None:
            return
        stats.rejected += 1
        stats.by_reason[reason] = stats.by_reason.get(reason, 0) + 1
        stats.unlogged += 1
        now = time.monotonic()
        if now - stats.last_log_wall >= 1.0:
            stats.last_log_wall = now
            log.warning("%s: rejected %d message(s) on %s (%s: %s); %d rejected so far",
                        self.name, stats.unlogged, topic, reason, detail, stats.rejected)
            stats.unlogged = 0

    def newest(self, topic: str) -> Any:
        return self._latest.get(topic)

    def tick(self, t: float) -> dict[str, Any]:
        """Run one step at time t with the newest valid inputs (after any queued retune)."""
        while self._retunes:
            self.apply_settings(self._retunes.popleft())
        self._update_stale(t)
        latest = self._latest
        start = time.perf_counter()
        out = self.step(t, {p.topic: latest.get(p.topic) for p in self.inputs})
        self.step_times_ms.append((time.perf_counter() - start) * 1e3)
        return out

    def _update_stale(self, t: float) -> None:
        if self.stale_after_s is None:
            return
        watched = self.required_inputs if self.required_inputs is not None else tuple(self._ports)
        now_stale = set()
        latest, offsets, limit = self._latest, self.stamp_offsets_ns, self.stale_after_s + 1e-9
        for topic in watched:
            msg = latest.get(topic)
            if msg is None:
                continue
            age = t + offsets.get(topic, 0) * 1e-9 - m.stamp_ns(msg) * 1e-9
            if age > limit:
                now_stale.add(topic)
                self.stats[topic].stale_steps += 1
        if not now_stale and not self.stale:  # the common case: nothing was or is stale
            self.stale = now_stale
            return
        for topic in now_stale - self.stale:
            log.warning("%s: input %s is stale (older than %.3g s); taking safe behaviour",
                        self.name, topic, self.stale_after_s)
            stats = self.stats[topic]
            stats.stale_since = t
            if len(stats.stale_spans) < STALE_SPANS_KEPT:
                stats.stale_spans.append([t, None])
        for topic in self.stale - now_stale:  # fresh again: the spell ends at this step
            self._end_stale(topic, t)
        for topic in now_stale:
            s = self.stats[topic]
            s.longest_stale_s = max(s.longest_stale_s, t - s.stale_since)
        self.stale = now_stale

    def _end_stale(self, topic: str, t: float) -> None:
        stats = self.stats[topic]
        log.info("%s: input %s is fresh again after %.3f s", self.name, topic, t - stats.stale_since)
        if stats.stale_spans and stats.stale_spans[-1][1] is None:
            stats.stale_spans[-1][1] = t
        stats.longest_stale_s = max(stats.longest_stale_s, t - stats.stale_since)
        stats.stale_since = None

    def retune(self, own: Any) -> None:
        """Queue validated own settings (one of `live_parameters` changed): applied by
        apply_settings before the next step, so a step never sees half a change. Safe to call
        from another thread (a ROS 2 parameter service)."""
        self._retunes.append(own)

    # -- for subclasses --------------------------------------------------------------------
    def apply_settings(self, own: Any) -> None:
        """Take new own settings in which only `live_parameters` differ."""
        raise NotImplementedError(f"{self.name} has no live parameters")

    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        """Compute outputs at time t: {topic: message or list of messages}."""
        raise NotImplementedError

    def diagnostics(self) -> dict[str, Any]:
        """Counters for metrics.json."""
        return {
            "inputs": {
                topic: {"received": s.received, "rejected": s.rejected, "stale_steps": s.stale_steps,
                        "rejected_by_reason": dict(s.by_reason),
                        **({"stale_spans": [list(x) for x in s.stale_spans],
                            "longest_stale_s": s.longest_stale_s} if s.stale_spans else {})}
                for topic, s in self.stats.items()
            }
        }
