"""Summaries of measured values (step and solve times, latencies) for metrics.json and reports."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def summary(values: Sequence[float]) -> dict[str, float | int | None]:
    """n, mean, p50, p99 and max of `values` (None where there are none)."""
    if len(values) == 0:
        return {"n": 0, "mean": None, "p50": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {"n": int(a.size), "mean": float(a.mean()), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}
