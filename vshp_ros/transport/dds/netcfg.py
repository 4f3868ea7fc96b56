"""`--interface NAME` and `--peer ADDRESS`: the Cyclone DDS configuration of a host of a run
split over machines, built and checked before any process starts (README "Nodes on separate
machines", docs/multi-host.md).

The flags stand for a Cyclone XML like config/cyclonedds-host.xml.template: bind to the
interface, no multicast (many plant networks block it), unicast discovery with every peer host
and this host's own address on that interface (its own processes find each other the same
way). A missing interface or an unresolvable peer is bad input (exit 2, named); the XML then
goes through the same check as any CYCLONEDDS_URI (env.check_cyclonedds_uri: Cyclone creates a
participant with it in a child process), so a configuration Cyclone refuses is named too.
The flags replace a CYCLONEDDS_URI of the environment for this command and its children.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import socket
import struct
import sys
from xml.sax.saxutils import quoteattr

from ...errors import InputError

#: SIOCGIFADDR: an interface's IPv4 address (Linux)
_SIOCGIFADDR = 0x8915

#: Participant announcements (SPDP) once a second, well inside the 10 s participant lease
#: (Discovery/LeaseDuration). Cyclone's default sends them every 8 s (lease - 2 s), and a
#: participant that sends a peer no data (the PLL, the Kalman filter and the MPC to the plant:
#: they only read its measurements) renews its lease there by little else; a 5 s partition that
#: swallows one announcement let the lease expire, the peer dropped the reader's endpoints, and
#: the reader stayed deaf until its next announcement, up to 8 s, or for the rest of the run
#: (issue 14 items 3 and 6, measured with bench/partition.py --trace). Once a second, a link
#: cut shorter than the lease (9 s) expires nothing, and after a longer one every participant
#: is found again within a second of the link coming back. Cost: one ~300-byte packet a second
#: per pair of participants. config/cyclonedds-*.xml carry the same element.
SPDP_INTERVAL_XML = "<SPDPInterval>1 s</SPDPInterval>"


def add_network_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", metavar="NAME",
                   help="the network interface DDS uses on this host (e.g. eth0); with --peer, builds the "
                        "Cyclone config (unicast discovery, no multicast) and checks it before anything starts")
    p.add_argument("--peer", action="append", default=[], metavar="ADDRESS",
                   help="another host of the run (name or IP address; repeatable), for unicast discovery")


def interface_address(name: str) -> str | None:
    """The IPv4 address of interface `name` (None: it has none)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            packed = fcntl.ioctl(s.fileno(), _SIOCGIFADDR, struct.pack("256s", name.encode()[:15]))
        except OSError:
            return None
    return socket.inet_ntoa(packed[20:24])


def check_interface(name: str) -> str:
    """The interface's IPv4 address; InputError naming --interface if it is missing or has none."""
    names = [n for _, n in socket.if_nameindex()]
    if name not in names:
        raise InputError(f"--interface {name}: no such network interface on this host (it has: {', '.join(names)})")
    addr = interface_address(name)
    if addr is None:
        raise InputError(f"--interface {name}: the interface has no IPv4 address (is it up and configured?)")
    return addr


def check_peer(peer: str) -> str:
    """The peer's IPv4 address; InputError naming --peer if it does not resolve."""
    try:
        infos = socket.getaddrinfo(peer, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as err:
        raise InputError(f"--peer {peer}: cannot be resolved ({err})") from None
    return infos[0][4][0]


def cyclone_xml(interface: str | None, peers: list[str]) -> str:
    """The Cyclone DDS configuration the flags stand for."""
    general = ("<Interfaces><NetworkInterface name=" + quoteattr(interface) + "/></Interfaces>"
               if interface else "") + "<AllowMulticast>false</AllowMulticast>"
    peer_xml = "".join(f"<Peer address={quoteattr(p)}/>" for p in peers)
    return (f'<CycloneDDS xmlns="https://cdds.io/config"><Domain id="any"><General>{general}</General>'
            f"<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>64"
            f"</MaxAutoParticipantIndex><Peers>{peer_xml}</Peers>{SPDP_INTERVAL_XML}</Discovery></Domain></CycloneDDS>")


def apply_network_flags(args: argparse.Namespace, env: dict[str, str] | None = None) -> bool:
    """Check --interface/--peer and set CYCLONEDDS_URI from them (in `env`, default os.environ);
    whether they were given. The caller then runs env.check_cyclonedds_uri."""
    interface, peers = getattr(args, "interface", None), list(getattr(args, "peer", []) or [])
    if not interface and not peers:
        return False
    env = os.environ if env is None else env
    own = [check_interface(interface)] if interface else ["localhost"]
    for peer in peers:
        check_peer(peer)
    if env.get("CYCLONEDDS_URI"):
        print("vshp: note: --interface/--peer replace CYCLONEDDS_URI for this command", file=sys.stderr)
    env["CYCLONEDDS_URI"] = cyclone_xml(interface, own + [p for p in peers if p not in own])
    return True
