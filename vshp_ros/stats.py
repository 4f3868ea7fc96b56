"""Summaries of measured values (step and solve times, latencies) for metrics.json and reports."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np

#: measurements kept per series: one hour of a 10 ms node, so a controller that runs for weeks
#: keeps bounded memory; summaries then cover the newest hour
WINDOW = 360_000


class Samples:
    """The newest `capacity` values of a measured series (a float64 ring buffer that grows as
    needed) and `total`, how many were ever appended."""

    def __init__(self, capacity: int = WINDOW):
        self.capacity = capacity
        self._buf = np.empty(min(1024, capacity))
        self.total = 0

    def append(self, value: float) -> None:
        n = self.total
        if n == len(self._buf) and n < self.capacity:
            self._buf = np.concatenate((self._buf, np.empty(min(n, self.capacity - n))))
        self._buf[n % self.capacity] = value
        self.total = n + 1

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    def values(self) -> np.ndarray:
        """The kept values (oldest first once the window has wrapped)."""
        n = len(self)
        if self.total <= self.capacity:
            return self._buf[:n]
        start = self.total % self.capacity
        return np.concatenate((self._buf[start:], self._buf[:start]))

    def newest(self, n: int) -> np.ndarray:
        """The newest `n` kept values (fewer if fewer are kept), oldest first, without copying the window."""
        k = min(n, len(self))
        if self.total <= self.capacity:
            return self._buf[self.total - k:self.total]
        return self._buf[(self.total - k + np.arange(k)) % self.capacity]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return self.values() if dtype is None else self.values().astype(dtype)

    def __iter__(self) -> Iterator[float]:
        return iter(self.values().tolist())


def summary(values: Sequence[float] | Samples | Iterable[float]) -> dict[str, float | int | None]:
    """n, mean, p50, p99 and max of `values` (None where there are none)."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"n": 0, "mean": None, "p50": None, "p99": None, "max": None}
    return {"n": int(a.size), "mean": float(a.mean()), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


# -- the metrics.json schema every backend (inproc, dds, rclpy) shares -------------------------------
#: keys of each node's entry under "nodes": its Node.diagnostics() ("inputs" and the node's own
#: counters), how many steps it took, their step times (`summary`, ms) and its rejected and
#: stale-input counts over all inputs. A backend may add keys of its own (dds: "sync", latency).
NODE_METRIC_KEYS = ("inputs", "steps", "step_time_ms", "rejected", "stale_steps")
#: keys of the "transport" section, the process-based backends' own (dds, rclpy; inproc has none),
#: that both write, each per node where it is a dict; either may add more.
TRANSPORT_METRIC_KEYS = ("clock", "processes", "ticks", "run_wall_s", "simulated_per_wall", "missed_deadlines",
                         "sync_timeouts", "rejected", "stale_steps", "step_time_ms", "cpu_s", "latency_ms")


def node_metrics(diagnostics: Mapping[str, Any], step_times_ms: Sequence[float] | Samples) -> dict[str, Any]:
    """A node's entry under metrics.json "nodes" (NODE_METRIC_KEYS) from its diagnostics() and
    its step times (ms)."""
    inputs = diagnostics.get("inputs", {})
    steps = step_times_ms.total if isinstance(step_times_ms, Samples) else len(step_times_ms)
    return {**diagnostics, "steps": steps, "step_time_ms": summary(step_times_ms),
            "rejected": sum(i.get("rejected", 0) for i in inputs.values()),
            "stale_steps": sum(i.get("stale_steps", 0) for i in inputs.values())}
