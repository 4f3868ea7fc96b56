"""The node contract (DESIGN.md §2).

A node has a name, a period (an integer number of base ticks), typed input and output ports,
and `step(t, inputs) -> outputs`, keeping its own state. A runtime (transport/) delivers to
`receive()` whatever arrives and calls `tick()` when the node is due; `tick()` hands `step()`
the newest *valid* message of each input (or None before the first one) and counts rejected
and stale inputs. Nodes never see how messages travel.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .. import messages as m
from ..stats import Samples

log = logging.getLogger("vshp_ros")

NS = "/vshp"

# Topic names (DESIGN.md §3).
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


def check_message(msg: Any, limits: Mapping[str, tuple[float, float]]) -> str | None:
    """Why `msg` is unusable (a NaN or Inf field, or one outside `limits`), or None."""
    for name, value in _numeric_fields(msg):
        values = value.tolist() if hasattr(value, "tolist") else [value]
        values = values if isinstance(values, list) else [values]
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                return f"{name} = {v}"
        if name in limits:
            lo, hi = limits[name]
            if not lo <= value <= hi:
                return f"{name} = {value} outside [{lo}, {hi}]"
    return None


@dataclass
class InputStats:
    received: int = 0
    rejected: int = 0
    stale_steps: int = 0
    last_log_wall: float = -1e9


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

    def __init__(self) -> None:
        self._latest: dict[str, Any] = {}
        self.stats: dict[str, InputStats] = {p.topic: InputStats() for p in self.inputs}
        self._ports = {p.topic: p for p in self.inputs}
        self.stale: set[str] = set()
        self.step_times_ms = Samples()

    @property
    def period_s(self) -> float:
        return self.period_ticks * self.tick_s

    # -- called by runtimes ----------------------------------------------------------------
    def receive(self, topic: str, msg: Any) -> bool:
        """Accept a message for input `topic`; reject (count, log at most once a second, keep
        the last good one) a message with NaN/Inf or out-of-range fields."""
        port = self._ports.get(topic)
        if port is None:
            return False
        stats = self.stats[topic]
        problem = check_message(msg, port.limits)
        if problem is not None:
            stats.rejected += 1
            now = time.monotonic()
            if now - stats.last_log_wall >= 1.0:
                stats.last_log_wall = now
                log.warning("%s: rejected message on %s (%s); %d rejected so far",
                            self.name, topic, problem, stats.rejected)
            return False
        stats.received += 1
        self._latest[topic] = msg
        return True

    def newest(self, topic: str) -> Any:
        return self._latest.get(topic)

    def tick(self, t: float) -> dict[str, Any]:
        """Run one step at time t with the newest valid inputs."""
        self._update_stale(t)
        start = time.perf_counter()
        out = self.step(t, {p.topic: self._latest.get(p.topic) for p in self.inputs})
        self.step_times_ms.append((time.perf_counter() - start) * 1e3)
        return out

    def _update_stale(self, t: float) -> None:
        if self.stale_after_s is None:
            return
        watched = self.required_inputs if self.required_inputs is not None else tuple(self._ports)
        now_stale = set()
        for topic in watched:
            msg = self._latest.get(topic)
            if msg is not None and t - m.stamp_ns(msg) * 1e-9 > self.stale_after_s + 1e-9:
                now_stale.add(topic)
                self.stats[topic].stale_steps += 1
        for topic in now_stale - self.stale:
            log.warning("%s: input %s is stale (older than %.3g s); taking safe behaviour",
                        self.name, topic, self.stale_after_s)
        self.stale = now_stale

    # -- for subclasses --------------------------------------------------------------------
    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        """Compute outputs at time t: {topic: message or list of messages}."""
        raise NotImplementedError

    def diagnostics(self) -> dict[str, Any]:
        """Counters for metrics.json."""
        return {
            "inputs": {
                topic: {"received": s.received, "rejected": s.rejected, "stale_steps": s.stale_steps}
                for topic, s in self.stats.items()
            }
        }
