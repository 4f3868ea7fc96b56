"""A run split over two hosts (netns_support.TwoHosts) with a link partition, for the partition
test and bench/partition.py (issue 14 item 6): the nodes of load-step-1pct started as `vshp node`
processes, realtime, one start time for all (or each on its own clock, `by_hand`), host A
holding the plant and the VSG and host B the estimators and controllers, so every node has
inputs that cross the link; the link cut for `cut_s` seconds. No tests here."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

HOST_A = ("plant_simulator", "vsg_controller")


def _wait_operational(hosts, timeout_s: float = 5.0) -> None:
    """Until the kernel has the link carrying traffic again: `ip link set up` returns at once,
    but the carrier comes on in the kernel's link watch, rate-limited to once a second for
    all interfaces of the machine (other namespaces' links too), and until then the device
    drops what it is given. The link "comes back" when its operstate is up at both ends."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        shown = [subprocess.run(["ip", "-n", hosts.ns[h], "-o", "link", "show", "dev", hosts.dev[h]],
                                capture_output=True, text=True).stdout for h in "AB"]
        if all(" state UP " in text for text in shown):
            return
        time.sleep(0.005)


def leases_lost(trace: Path, t0: float, t_end: float) -> list[str]:
    """The Cyclone trace lines (NODE: line) where a node gave a peer participant up for lost
    (its lease expired) between `t0` and `t_end` (wall clock)."""
    lost = []
    for log in sorted(trace.glob("*.log")):
        for line in log.read_text(errors="replace").splitlines():
            if "lease expired" in line and t0 <= float(line.split()[0]) <= t_end:
                lost.append(f"{log.stem}: {line[:160]}")
    return lost


def _mute(hosts, host: str, on: bool) -> None:
    """`host`'s end of the link drops everything it would send (a FIFO of length 0), or sends again."""
    cmd = ["replace", "root", "pfifo", "limit", "0"] if on else ["del", "root"]
    subprocess.run(["tc", "-n", hosts.ns[host], "qdisc", cmd[0], "dev", hosts.dev[host], *cmd[1:]], check=True,
                   capture_output=True, text=True)


def _pin_neighbours(hosts) -> None:
    """Each end's neighbour entry for the other, permanent (no ARP): an experiment's knob, to
    tell what ARP after the link comes back costs from what the DDS protocol does."""
    for h in "AB":
        o = hosts.other(h)
        mac = subprocess.run(["ip", "-n", hosts.ns[o], "-o", "link", "show", "dev", hosts.dev[o]], capture_output=True,
                             text=True, check=True).stdout.split("link/ether ")[1].split()[0]
        subprocess.run(["ip", "-n", hosts.ns[h], "neigh", "replace", hosts.addr[o], "lladdr", mac, "dev", hosts.dev[h],
                        "nud", "permanent"], check=True, capture_output=True, text=True)


def _arp_retry(hosts, ms: int) -> None:
    """Each end's ARP retry interval on the link (net.ipv4.neigh.DEV.retrans_time_ms, the
    kernel's default 1000), set in the host's own namespace: the operating system's knob for
    how soon a lost ARP request after the link comes back is asked again."""
    for h in "AB":
        subprocess.run(["ip", "netns", "exec", hosts.ns[h], "sysctl", "-q", "-w",
                        f"net.ipv4.neigh.{hosts.dev[h]}.retrans_time_ms={ms}"], check=True, capture_output=True,
                       text=True)


def run_once(out: Path, duration: float, cut_at: float, cut_s: float, domain: int, link: str = "veth",
             by_hand: bool = False, trace: Path | None = None, mute_b_s: float = 0.0,
             pin_neighbours: bool = False, packets: bool = True, arp_retry_ms: int | None = None) -> dict:
    """One run; `trace`: a directory for each node's Cyclone trace (discovery) and packet
    capture (NODE.log, NODE.pcap unless not `packets`), to see what the wire did after the link came back;
    `mute_b_s`: host B sends nothing for this long after the link is back (its egress drops
    every packet: what a late carrier or ARP on one side does), so the first requests for
    what was lost (ACKNACKs) and B's own data after the cut are lost; `pin_neighbours`: no ARP
    on the link (permanent neighbour entries, set again when the link is back); `arp_retry_ms`:
    the ARP retry interval of both ends (the kernel's default when None)."""
    from netns_support import TwoHosts

    from vshp_ros.config import resolve
    from vshp_ros.nodes.registry import node_names

    sc, _ = resolve("load-step-1pct")
    names = node_names(sc)
    out.mkdir(parents=True, exist_ok=True)
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    with TwoHosts(link, name="part") as hosts:
        try:
            if pin_neighbours:
                _pin_neighbours(hosts)
            if arp_retry_ms is not None:
                _arp_retry(hosts, arp_retry_ms)
            for name in names:
                host = "A" if name in HOST_A else "B"
                xml = hosts.cyclone_xml(host)
                if trace is not None:
                    trace.mkdir(parents=True, exist_ok=True)
                    pcap = f"<PacketCaptureFile>{trace}/{name}.pcap</PacketCaptureFile>" if packets else ""
                    tracing = (f"<Tracing><Category>discovery</Category><OutputFile>{trace}/{name}.log</OutputFile>"
                               f"{pcap}</Tracing>")
                    xml = xml.replace("</Domain>", f"{tracing}</Domain>")
                env = {**os.environ, "PYTHONPATH": str(REPO), "CYCLONEDDS_URI": xml,
                       "ROS_DOMAIN_ID": str(domain), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
                logs[name] = open(out / f"{name}.log", "wb")  # noqa: SIM115
                procs[name] = hosts.popen(host, [
                    sys.executable, "-m", "vshp_ros.cli", "node", name, "--backend", "dds", "--scenario",
                    "load-step-1pct", "--clock", "realtime", "--duration", str(duration), "--run-id", "partition",
                    "--report", str(out / f"{name}.json"), "--control", "none" if by_hand else "stdin",
                    "--discovery-timeout", "60"],
                    env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=logs[name])
            for name, p in procs.items():
                for raw in p.stdout:
                    if raw.startswith(b"VSHP_READY"):
                        break
                else:
                    raise SystemExit(f"{name} exited before ready: {(out / f'{name}.log').read_text()[-2000:]}")
            t0 = time.time() + 1.0
            for p in procs.values():
                if by_hand:  # each node starts on its own clock once ready (about now)
                    t0 = time.time()
                else:
                    p.stdin.write(f"GO {t0!r}\n".encode())
                    p.stdin.flush()
            time.sleep(max(0.0, t0 + cut_at - time.time()))
            hosts.partition()
            t_down = time.time() - t0
            if mute_b_s > 0:
                _mute(hosts, "B", True)
            time.sleep(cut_s)
            hosts.partition(down=False)
            if pin_neighbours:  # taking a link down flushes even permanent entries on that end
                _pin_neighbours(hosts)
            t_up_asked = time.time() - t0
            _wait_operational(hosts)
            t_up = time.time() - t0
            if mute_b_s > 0:
                time.sleep(mute_b_s)
                _mute(hosts, "B", False)
            for p in procs.values():
                p.wait(duration + 120)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
            for f in logs.values():
                f.close()
    # per input: how long after the link came back the stale spell of the partition ended
    # (None: never); later spells (a loaded machine's hiccups) are counted apart
    result = {"t0": t0, "leases_lost": leases_lost(trace, t0, t0 + duration) if trace is not None else None,
              "t_down": t_down, "t_up": t_up, "t_up_asked": t_up_asked, "inputs": {}, "later_spells": {},
              "exit": {n: p.returncode for n, p in procs.items()}}
    for name in names:
        rep = json.loads((out / f"{name}.json").read_text())
        for topic, s in rep["diagnostics"]["inputs"].items():
            spans = s.get("stale_spans", [])
            during = [sp for sp in spans if t_down - 1.0 <= sp[0] <= t_up]
            if not during:
                continue
            end = during[-1][1]
            result["inputs"][f"{name} {topic}"] = None if end is None else end - t_up
            later = sum(sp[0] > t_up for sp in spans)
            if later:
                result["later_spells"][f"{name} {topic}"] = later
    return result
