"""Inputs recover after a link partition (issue 14 item 6), on real DDS processes split over two
network namespaces joined by a veth pair the test creates (test/partition_support.py): the
link cut for 5 s in realtime; once it is back, every node's inputs are fresh again, and no
participant lost its lease meanwhile. Before the discovery timing of config/cyclonedds-*.xml
(an announcement a second, netcfg.SPDP_INTERVAL_XML), a 5 s cut could expire the lease of a
participant that sends its peer no data (the PLL, the Kalman filter, the MPC at the plant): the
plant dropped that reader's endpoints and the reader was deaf until its next announcement, up
to 8 s, or for the rest of the run. The 1 s target is a figure, measured over 10 runs by
bench/partition.py (README "When a part fails"); the test's bound holds on a loaded 2-core
machine (ARP after the link comes back can cost a second or two of its own)."""

from __future__ import annotations

import os

import pytest
from netns_support import available
from partition_support import run_once

REASON = available()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"two hosts need network namespaces: {REASON}")

#: every input fresh again within this of the link coming back (measured: at most 0.2 s; a lost
#: ARP exchange when the link comes back costs 1 s per try)
RECOVERY_S = 3.0


def _domain() -> int:
    return 1 + (os.getpid() + 50) % 100  # not the session's loopback domain: these hosts are separate


def test_after_a_5_s_partition_every_input_is_fresh_again(tmp_path):
    r = run_once(tmp_path, duration=17.0, cut_at=4.0, cut_s=5.0, domain=_domain(), trace=tmp_path / "trace",
                 packets=False)
    # the cut was felt: the inputs that cross the link went stale (each node holds them) ...
    crossing = {"plant_simulator /vshp/setpoints", "pll_estimator /vshp/plant/voltage",
                "kalman_filter /vshp/plant/measurement", "vsg_controller /vshp/estimator/frequency"}
    assert crossing <= set(r["inputs"]), r
    # ... and every one of them came back, none stale for the rest of the run
    late = {k: v for k, v in r["inputs"].items() if v is None or v > RECOVERY_S}
    assert not late, r
    assert set(r["exit"].values()) <= {0, 4}, r  # 4: stale past the limit, a degraded run (health.py)
    # no participant was given up for lost: the cut was shorter than the lease, and a dropped
    # reader stays deaf whatever its inputs' own recovery (the cause of the stalls measured before)
    assert r["leases_lost"] == [], r
