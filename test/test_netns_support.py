"""The two-host test bed (netns_support.py, tun_relay.py) does what the split-run tests rely
on: the link carries traffic, a partition cuts it and its end restores it, the relay's delay and
loss are those asked for, and Cyclone DDS crosses it with each host's configuration."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys

import pytest
from netns_support import TwoHosts, available

REASON = available()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"two hosts need network namespaces: {REASON}")

ECHO_SERVER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind((sys.argv[1], 47000))
print("ready", flush=True)
while True:
    data, addr = s.recvfrom(2048)
    s.sendto(data, addr)
"""

ECHO_CLIENT = """
import json, socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.settimeout(float(sys.argv[3]))
rtts = []
for i in range(int(sys.argv[2])):
    t0 = time.monotonic()
    try:
        s.sendto(str(i).encode(), (sys.argv[1], 47000))
    except OSError:  # the link is down: no route
        continue
    try:
        while True:
            data, _ = s.recvfrom(2048)
            if data == str(i).encode():
                rtts.append((time.monotonic() - t0) * 1e3)
                break
    except socket.timeout:
        pass
print(json.dumps(rtts))
"""


def _echo(hosts: TwoHosts, n: int, timeout_s: float = 0.3) -> list[float]:
    """Round-trip times (ms) of the echoes A got back from B, of n sent."""
    done = hosts.run("A", [sys.executable, "-c", ECHO_CLIENT, hosts.addr["B"], str(n), str(timeout_s)],
                     capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture
def echo_server():
    procs = []

    def start(hosts: TwoHosts) -> None:
        proc = hosts.popen("B", [sys.executable, "-c", ECHO_SERVER, hosts.addr["B"]], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        procs.append(proc)

    yield start
    for proc in procs:
        proc.kill()
        proc.wait()


def test_the_veth_link_carries_traffic_and_a_partition_cuts_it(echo_server):
    with TwoHosts("veth") as hosts:
        echo_server(hosts)
        assert len(_echo(hosts, 20)) == 20
        hosts.partition()
        assert _echo(hosts, 5) == []
        hosts.partition(down=False)
        assert len(_echo(hosts, 20, timeout_s=1.0)) >= 19  # the first may wait for neighbour discovery
        names = [hosts.ns["A"], hosts.ns["B"]]
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names)  # nothing left behind


def test_the_relay_delays_and_drops_as_asked(echo_server):
    with TwoHosts("relay", delay_ms=20.0, jitter_ms=2.0, loss=0.1, seed=3) as hosts:
        echo_server(hosts)
        rtts = _echo(hosts, 300)
    # two crossings a round trip: 40 +- 4 ms (plus the scheduler); 0.9^2 = 81 % come back
    assert 38.0 <= statistics.median(rtts) <= 60.0, statistics.median(rtts)
    assert min(rtts) >= 35.0
    assert 0.70 <= len(rtts) / 300 <= 0.90, len(rtts)


def test_the_relay_without_impairment_is_a_clean_link(echo_server):
    with TwoHosts("relay") as hosts:
        echo_server(hosts)
        assert len(_echo(hosts, 50)) == 50


def test_cyclone_dds_crosses_the_link_with_each_hosts_configuration():
    with TwoHosts("veth") as hosts:
        env = {h: {**os.environ, "CYCLONEDDS_URI": hosts.cyclone_xml(h), "ROS_DOMAIN_ID": "37"} for h in "AB"}
        echo = hosts.popen("A", [sys.executable, "-m", "vshp_ros.transport.dds.probe", "echo", "/vshp/setpoints",
                                 "--count", "1", "--timeout", "40"], env=env["A"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
        pub = (
            "import sys\n"
            "from vshp_ros.transport.dds.probe import publish\n"
            "from vshp_ros.nodes import base\n"
            "sys.exit(0 if publish(base.SETPOINTS, {'g_ref': 0.77}, count=20, period_s=0.2, "
            "match_timeout_s=30.0) else 1)\n")
        sent = hosts.run("B", [sys.executable, "-c", pub], env=env["B"], capture_output=True, text=True, timeout=90)
        out, err = echo.communicate(timeout=90)
    assert sent.returncode == 0, sent.stderr[-2000:]
    got = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert got and got[0]["g_ref"] == 0.77, err[-2000:]
