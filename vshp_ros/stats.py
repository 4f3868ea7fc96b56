"""Summaries of measured values (step and solve times, latencies) for metrics.json and reports."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence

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
