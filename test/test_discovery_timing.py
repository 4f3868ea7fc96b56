"""Every Cyclone configuration the project ships or builds announces its participants often enough
that a link cut shorter than the participant lease expires none (issue 14 item 6): with
Cyclone's default (an announcement every lease - 2 s = 8 s), a 5 s partition let the plant drop
a reader's endpoints and the reader stayed deaf until its next announcement (README "When a part
fails"; bench/partition.py measures the recovery, test_dds_partition checks it on two hosts)."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from netns_support import TwoHosts

from vshp_ros.transport.dds.netcfg import cyclone_xml

REPO = Path(__file__).resolve().parent.parent
NS = "{https://cdds.io/config}"
#: Cyclone's default participant lease (Discovery/LeaseDuration), which none of them changes
LEASE_S = 10.0
#: a cut this long must not expire a lease: the 5 s partition of the bench and the test, with margin
CUT_S = 8.0
_UNITS = {"ms": 1e-3, "s": 1.0, "min": 60.0}


def _seconds(text: str) -> float:
    m = re.fullmatch(r"\s*([0-9.]+)\s*(ms|s|min)\s*", text)
    assert m, f"not a Cyclone duration: {text!r}"
    return float(m.group(1)) * _UNITS[m.group(2)]


def _discovery(xml: str) -> ET.Element:
    root = ET.fromstring(xml)
    found = root.find(f"{NS}Domain/{NS}Discovery")
    if found is None:  # a root without the namespace (inline XML may leave it out)
        found = root.find("Domain/Discovery")
    assert found is not None, xml
    return found


def _timing(xml: str) -> tuple[float, float]:
    disc = _discovery(xml)
    spdp = disc.find(f"{NS}SPDPInterval")
    lease = disc.find(f"{NS}LeaseDuration")
    assert spdp is not None, "no Discovery/SPDPInterval: Cyclone would announce every 8 s"
    return _seconds(spdp.text or ""), _seconds(lease.text) if lease is not None else LEASE_S


CONFIGS = {
    "cyclonedds-loopback.xml": lambda: (REPO / "config" / "cyclonedds-loopback.xml").read_text(),
    "cyclonedds-host.xml.template": lambda: (REPO / "config" / "cyclonedds-host.xml.template").read_text(),
    "--interface/--peer": lambda: cyclone_xml("eth0", ["10.0.0.1", "10.0.0.2"]),
    "test bed (netns_support)": lambda: TwoHosts("veth").cyclone_xml("A"),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_a_cut_shorter_than_the_lease_expires_no_participant(name):
    spdp, lease = _timing(CONFIGS[name]())
    # the last announcement before the cut is at most `spdp` old when the cut begins, and the
    # first one after it arrives at most `spdp` after the link is back: both inside the lease
    assert spdp + CUT_S < lease, (name, spdp, lease)
    # and after a longer cut, a participant is found again within a second of the link's return
    assert spdp <= 1.0, (name, spdp)
