#!/usr/bin/env python3
"""What a realtime `ros2 launch ... record:=true` bag loses (issue 16 item 7; a benchmark, not a
test): each node's published count, from its own /diagnostics ("steps": one message per output
per step), against the messages of that output in the bag up to the same stamp. The rest of a
shortfall is ticks a node skipped (it never published them: "skipped_ticks"), not loss.

    source /opt/ros/jazzy/env.sh && source <ws>/install/setup.bash
    python bench/launch_record.py --duration 60          # launches, records, counts
    python bench/launch_record.py --bag BAG              # counts an existing launch bag
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

#: one output per node whose messages are one per step (the node's own stamp)
OUTPUT = {"plant_simulator": "/plant/measurement", "pll_estimator": "/estimator/frequency",
          "kalman_filter": "/kalman/estimate", "mpc_controller": "/mpc/diagnostics",
          "vsg_controller": "/vsg/command"}


def count(bag: Path, namespace: str = "/vshp") -> list[dict]:
    from vshp_ros.bag import read_messages

    last: dict[str, tuple[int, int, int]] = {}  # node -> (stamp ns, steps, skipped)
    stamps: dict[str, list[int]] = {n: [] for n in OUTPUT}
    wire = {namespace + t: n for n, t in OUTPUT.items()}
    for topic, msg in read_messages(bag, ["/diagnostics", *wire]):
        if topic == "/diagnostics":
            for st in msg.status:
                node, _, part = st.name.partition(": ")
                if node in OUTPUT and part == "timing":
                    kv = {v.key: v.value for v in st.values}
                    ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                    last[node] = (ns, int(kv["steps"]), int(kv.get("skipped_ticks", 0)))
        else:
            stamps[wire[topic]].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    rows = []
    for node, (ns, steps, skipped) in sorted(last.items()):
        in_bag = sum(s <= ns for s in stamps[node])
        rows.append({"node": node, "output": OUTPUT[node], "published": steps, "in_bag": in_bag,
                     "lost": steps - in_bag, "skipped_ticks": skipped})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--scenario", default="load-step-1pct")
    ap.add_argument("--bag", type=Path, help="count this bag instead of launching")
    args = ap.parse_args()
    bag = args.bag
    if bag is None:
        bag = Path(tempfile.mkdtemp(prefix="vshp-launch-record-")) / "bag"
        load = os.getloadavg()[0]
        subprocess.run(["ros2", "launch", "vshp_ros", "vshp.launch.py", f"scenario:={args.scenario}",
                        "clock:=realtime", f"duration:={args.duration:g}", "record:=true", f"bag:={bag}"],
                       check=True, stdout=subprocess.DEVNULL)
        print(f"launch: {args.scenario}, realtime, {args.duration:g} s; load average {load:.1f} -> "
              f"{os.getloadavg()[0]:.1f}; bag {bag}")
    print(f"{'node':16} {'output':22} {'published':>9} {'in bag':>7} {'lost':>5} {'skipped ticks':>13}")
    for r in count(bag):
        print(f"{r['node']:16} {r['output']:22} {r['published']:9d} {r['in_bag']:7d} {r['lost']:5d} "
              f"{r['skipped_ticks']:13d}")


if __name__ == "__main__":
    main()
