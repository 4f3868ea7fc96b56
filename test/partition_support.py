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


def run_once(out: Path, duration: float, cut_at: float, cut_s: float, domain: int, link: str = "veth",
             by_hand: bool = False) -> dict:
    from netns_support import TwoHosts

    from vshp_ros.config import resolve
    from vshp_ros.nodes.registry import node_names

    sc, _ = resolve("load-step-1pct")
    names = node_names(sc)
    out.mkdir(parents=True, exist_ok=True)
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    with TwoHosts(link) as hosts:
        try:
            for name in names:
                host = "A" if name in HOST_A else "B"
                env = {**os.environ, "PYTHONPATH": str(REPO), "CYCLONEDDS_URI": hosts.cyclone_xml(host),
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
            time.sleep(cut_s)
            hosts.partition(down=False)
            t_up_asked = time.time() - t0
            _wait_operational(hosts)
            t_up = time.time() - t0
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
    result = {"t_down": t_down, "t_up": t_up, "t_up_asked": t_up_asked, "inputs": {}, "later_spells": {},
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
