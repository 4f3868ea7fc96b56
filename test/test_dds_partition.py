"""Inputs recover after a link partition (issue 14 item 6), on real DDS processes split over two
network namespaces joined by a veth pair the test creates (test/partition_support.py): the
link cut for 5 s in realtime; once it is back, every node's inputs are fresh again within 1 s.
Measured over 10 runs by bench/partition.py."""

from __future__ import annotations

import os

import pytest
from netns_support import available
from partition_support import run_once

REASON = available()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"two hosts need network namespaces: {REASON}")

#: the target of issue 14 item 6
RECOVERY_S = 1.0


def _domain() -> int:
    return 1 + (os.getpid() + 50) % 100  # not the session's loopback domain: these hosts are separate


def test_after_a_5_s_partition_every_input_is_fresh_again_within_1_s(tmp_path):
    r = run_once(tmp_path, duration=14.0, cut_at=4.0, cut_s=5.0, domain=_domain())
    # the cut was felt: the inputs that cross the link went stale (each node holds them) ...
    crossing = {"plant_simulator /vshp/setpoints", "pll_estimator /vshp/plant/voltage",
                "kalman_filter /vshp/plant/measurement", "vsg_controller /vshp/estimator/frequency"}
    assert crossing <= set(r["inputs"]), r
    # ... and every one of them came back within 1 s of the link
    late = {k: v for k, v in r["inputs"].items() if v is None or v > RECOVERY_S}
    assert not late, r
    assert set(r["exit"].values()) <= {0, 4}, r  # 4: stale past the limit, a degraded run (health.py)
