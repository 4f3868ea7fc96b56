#!/usr/bin/env python3
"""Partition recovery (issue 14 item 6; a benchmark, not a test): the nodes of load-step-1pct
split over two network namespaces joined by a veth pair (test/netns_support.py), realtime, one
start time for all, the link cut for --cut seconds; prints per run and input how long after the
link came back each node's inputs were fresh again (target: every one within 1 s).

    sudo python bench/partition.py --repeat 10          # needs root (ip netns)
    sudo python bench/partition.py --repeat 3 --trace --pcap --mute-b 3 --pin-neighbours
    sudo python bench/partition.py --repeat 10 --arp-retry-ms 200

--trace counts the participant leases lost (each node's Cyclone discovery trace), --pcap keeps
each node's packets for bench/rtps_pcap.py; --mute-b and --pin-neighbours are the experiments
that told a lost lease (README "When a part fails") from ARP and from a lost ACKNACK;
--arp-retry-ms tries the host setting that shortens an ARP retry after the link comes back.

Host A: plant_simulator and vsg_controller; host B: the estimators and controllers, so every
node has inputs that cross the link. Stale spells come from each node's report
(`inputs.TOPIC.stale_spans`, node time = seconds since the common start at rtf 1).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "test"))

from partition_support import run_once  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=16.0)
    ap.add_argument("--cut-at", type=float, default=4.0)
    ap.add_argument("--cut", type=float, default=5.0)
    ap.add_argument("--link", default="veth", choices=("veth", "relay"))
    ap.add_argument("--by-hand", action="store_true",
                    help="--control none: each node on its own clock (learns the offsets), as started by hand")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--mute-b", type=float, default=0.0, metavar="S",
                    help="host B sends nothing for S s after the link is back (its first ACKNACKs are lost)")
    ap.add_argument("--pin-neighbours", action="store_true",
                    help="permanent neighbour entries on the link (no ARP when it comes back)")
    ap.add_argument("--arp-retry-ms", type=int, default=None, metavar="MS",
                    help="both ends' ARP retry interval (net.ipv4.neigh.DEV.retrans_time_ms; kernel default 1000)")
    ap.add_argument("--trace", action="store_true",
                    help="each node's Cyclone discovery trace in RUN/trace/NODE.log (participant leases lost)")
    ap.add_argument("--pcap", action="store_true",
                    help="with --trace, also each node's packet capture (RUN/trace/NODE.pcap, for bench/rtps_pcap.py)")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "44")))
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="vshp-partition-"))
    print(f"load: {os.getloadavg()[0]:.2f}; runs in {out}")
    worst_all = []
    for i in range(args.repeat):
        r = run_once(out / f"run{i}", args.duration, args.cut_at, args.cut, args.domain, args.link, args.by_hand,
                     trace=out / f"run{i}" / "trace" if args.trace else None, mute_b_s=args.mute_b,
                     pin_neighbours=args.pin_neighbours, packets=args.pcap, arp_retry_ms=args.arp_retry_ms)
        (out / f"run{i}" / "result.json").write_text(json.dumps(r, indent=1))
        rec = r["inputs"]
        worst = max((v if v is not None else float("inf")) for v in rec.values()) if rec else 0.0
        worst_all.append(worst)
        never = [k for k, v in rec.items() if v is None]
        print(f"run {i}: link down {r['t_down']:.2f}-{r['t_up']:.2f} s (up asked at {r['t_up_asked']:.2f}); "
              "fresh again after the link "
              f"came back: worst {worst:.3f} s; never: {never or 'none'}; exits {set(r['exit'].values())}; "
              f"stale spells later (load): {r['later_spells'] or 'none'}")
        if r["leases_lost"] is not None:
            print(f"    participant leases lost during the run: {len(r['leases_lost'])}")
            for line in r["leases_lost"][:6]:
                print(f"      {line}")
        for k, v in sorted(rec.items()):
            print(f"    {k}: {'never' if v is None else f'{v:+.3f} s'}")
    ok = sum(w <= 1.0 for w in worst_all)
    print(f"{ok} of {len(worst_all)} runs: every input fresh within 1 s; load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
