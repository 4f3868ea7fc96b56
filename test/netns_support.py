"""Two hosts on one machine, for tests and benchmarks of runs split over machines: two network
namespaces that the caller creates and deletes, joined by a link, with addresses inside the
namespaces only (never the machine's own interfaces; traffic stays inside them).

- `TwoHosts(link="veth")`: a veth pair, a clean link; `partition()` takes host A's end down.
- `TwoHosts(link="relay", delay_ms=..., jitter_ms=..., loss=..., duplicate=...)`: a TUN device
  in each namespace and a user-space relay (tun_relay.py) between them that delays, jitters
  (and so reorders), drops and duplicates packets: this kernel has no netem qdisc.

Each host gets a Cyclone DDS configuration (`cyclone_xml(host)`) that binds to its end of the
link and names the other host as its peer, as two real machines would be configured.
Needs root and `ip netns`; `available()` says why not, for a skip.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from vshp_ros.transport.dds.netcfg import SPDP_INTERVAL_XML

HERE = Path(__file__).resolve().parent
SUBNET = "10.231"  # inside the test's own namespaces only


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


def available() -> str | None:
    """Why two namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    name = f"vshpprobe{os.getpid() % 100000}"
    try:
        made = _ip("netns", "add", name, check=False)
    except FileNotFoundError:
        return "the ip command (iproute2) is missing"
    if made.returncode != 0:
        return f"ip netns add is not permitted here: {made.stderr.strip()}"
    _ip("netns", "del", name, check=False)
    if not Path("/dev/net/tun").exists():
        return "/dev/net/tun is missing (the impaired link needs TUN devices)"
    return None


class TwoHosts:
    """Hosts "A" and "B". Use as a context manager; everything is removed on exit."""

    def __init__(self, link: str = "veth", *, delay_ms: float = 0.0, jitter_ms: float = 0.0, loss: float = 0.0,
                 duplicate: float = 0.0, seed: int = 1, name: str = "vshp") -> None:
        if link not in ("veth", "relay"):
            raise ValueError(f"link {link!r}: veth or relay")
        tag = f"{os.getpid() % 10000}{int(time.monotonic() * 1000) % 1000}"
        self.link = link
        self.ns = {"A": f"{name}A{tag}", "B": f"{name}B{tag}"}  # `name`: whose namespaces they are
        self.dev = {"A": f"{name[:4]}a{tag}", "B": f"{name[:4]}b{tag}"}  # at most 15 characters
        octet = 1 + os.getpid() % 250
        self.addr = {"A": f"{SUBNET}.{octet}.1", "B": f"{SUBNET}.{octet}.2"}
        self.impairment = {"delay_ms": delay_ms, "jitter_ms": jitter_ms, "loss": loss, "duplicate": duplicate,
                           "seed": seed}
        self.relay: subprocess.Popen | None = None

    # -- set-up and tear-down -----------------------------------------------------------------
    def __enter__(self) -> TwoHosts:
        try:
            for host in "AB":
                _ip("netns", "add", self.ns[host])
                _ip("-n", self.ns[host], "link", "set", "lo", "up")
            if self.link == "veth":
                _ip("link", "add", self.dev["A"], "type", "veth", "peer", "name", self.dev["B"])
                for host in "AB":
                    _ip("link", "set", self.dev[host], "netns", self.ns[host])
            else:
                self._start_relay()
            for host in "AB":
                _ip("-n", self.ns[host], "addr", "add", f"{self.addr[host]}/24", "dev", self.dev[host])
                _ip("-n", self.ns[host], "link", "set", self.dev[host], "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def _start_relay(self) -> None:
        imp = self.impairment
        cmd = ["ip", "netns", "exec", self.ns["A"], sys.executable, str(HERE / "tun_relay.py"),
               self.dev["A"], self.ns["B"], self.dev["B"], "--delay-ms", str(imp["delay_ms"]),
               "--jitter-ms", str(imp["jitter_ms"]), "--loss", str(imp["loss"]),
               "--duplicate", str(imp["duplicate"]), "--seed", str(imp["seed"])]
        self.relay = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.relay.stdout.readline().strip()
        if line != "ready":
            raise RuntimeError(f"tun_relay did not start: {line} {self.relay.stderr.read()[-500:]}")

    def __exit__(self, *_exc: object) -> None:
        if self.relay is not None and self.relay.poll() is None:
            self.relay.terminate()
            try:
                self.relay.wait(10)
            except subprocess.TimeoutExpired:
                self.relay.kill()
        for host in "AB":
            _ip("netns", "del", self.ns[host], check=False)

    # -- use ----------------------------------------------------------------------------------
    def command(self, host: str, cmd: list[str]) -> list[str]:
        """`cmd` as run on `host`."""
        return ["ip", "netns", "exec", self.ns[host], *cmd]

    def popen(self, host: str, cmd: list[str], **kwargs) -> subprocess.Popen:
        return subprocess.Popen(self.command(host, cmd), **kwargs)

    def run(self, host: str, cmd: list[str], **kwargs) -> subprocess.CompletedProcess:
        return subprocess.run(self.command(host, cmd), **kwargs)

    def partition(self, down: bool = True) -> None:
        """Cut (or restore) the link: host A's end of it down (up)."""
        _ip("-n", self.ns["A"], "link", "set", self.dev["A"], "down" if down else "up")

    def other(self, host: str) -> str:
        return "B" if host == "A" else "A"

    def cyclone_xml(self, host: str) -> str:
        """Cyclone DDS configuration of `host`: its end of the link, unicast discovery with the
        other host (and itself, for its own processes) as peers, and the project's discovery
        timing (netcfg.SPDP_INTERVAL_XML, as `--interface/--peer` build it)."""
        return (f'<CycloneDDS xmlns="https://cdds.io/config"><Domain id="any"><General><Interfaces>'
                f'<NetworkInterface name="{self.dev[host]}"/></Interfaces><AllowMulticast>false</AllowMulticast>'
                f'</General><Discovery><ParticipantIndex>auto</ParticipantIndex>'
                f'<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers>'
                f'<Peer address="{self.addr[host]}"/><Peer address="{self.addr[self.other(host)]}"/>'
                f'</Peers>{SPDP_INTERVAL_XML}</Discovery></Domain></CycloneDDS>')
