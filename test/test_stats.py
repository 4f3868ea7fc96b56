"""Measured series keep bounded memory: the newest window, and the total count."""

from __future__ import annotations

import numpy as np

from vshp_ros.stats import Samples, summary


def test_samples_keep_the_newest_window_in_order():
    s = Samples(capacity=5)
    for v in range(12):
        s.append(float(v))
    assert s.total == 12 and len(s) == 5
    np.testing.assert_array_equal(s.values(), [7, 8, 9, 10, 11])
    assert summary(s)["n"] == 5 and summary(s)["max"] == 11.0 and summary(s)["mean"] == 9.0
    assert max(s) == 11.0


def test_samples_grow_until_their_capacity():
    s = Samples(capacity=5000)
    for v in range(3000):
        s.append(float(v))
    assert len(s) == 3000 and summary(s)["p50"] == np.percentile(np.arange(3000.0), 50)
    assert summary(Samples())["n"] == 0 and summary([])["max"] is None
