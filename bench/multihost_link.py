"""A realtime run split over two hosts against the link between them (issue 15, item 5): the
owner (plant, recorder) on host A, `vshp join` (the four controllers) on host B, two network
namespaces joined by a veth pair or by the user-space impaired relay (test/tun_relay.py), so
every tick crosses the link twice. Prints, per link, the realtime run's largest |ΔP_g| from
lockstep, its tick-to-tick std ratio, the missed deadlines over all nodes, the PLL relocks, the
plant's held-command steps, and the messages lost on the link and from the bag. Needs root.

    .venv/bin/python bench/multihost_link.py [--duration 10]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "test"))

from netns_support import TwoHosts, available  # noqa: E402
from test_multihost import split_run  # noqa: E402

from vshp_ros.orchestrator import RunRequest, run  # noqa: E402
from vshp_ros.results import Timeseries  # noqa: E402
from vshp_ros.tracking import compare  # noqa: E402

LINKS = [
    ("veth, clean", "veth", {}),
    ("relay 5 ± 2 ms, 1 % loss", "relay", {"delay_ms": 5.0, "jitter_ms": 2.0, "loss": 0.01}),
    ("relay 10 ± 5 ms, 2 % loss", "relay", {"delay_ms": 10.0, "jitter_ms": 5.0, "loss": 0.02}),
    ("relay 20 ± 10 ms, 5 % loss, 5 % dup", "relay", {"delay_ms": 20.0, "jitter_ms": 10.0, "loss": 0.05,
                                                     "duplicate": 0.05}),
]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--only", type=int, action="append", help="only these rows (0-based; repeatable)")
    args = p.parse_args()
    why = available()
    if why:
        print(f"cannot make two hosts here: {why}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="vshp-mh-") as tmp:
        lock = run(RunRequest("load-step-1pct", Path(tmp) / "lock", duration_s=args.duration, plots=False))
        print(f"load average {os.getloadavg()[0]:.1f}; realtime, {args.duration:.0f} s simulated, load-step-1pct")
        print("| link | max abs dP_g (pu) | std ratio | missed deadlines | PLL relocks | plant held steps "
              "| lost on link | lost from bag | tracks | degraded |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for i, (label, link, imp) in enumerate(LINKS):
            if args.only and i not in args.only:
                continue
            out = Path(tmp) / f"row{i}"
            out.mkdir()
            with TwoHosts(link, **imp) as hosts:
                owner, _join = split_run(hosts, out, "realtime", args.duration)
            if owner.returncode not in (0, 4):  # 4: degraded, with its metrics
                print(f"| {label} | run failed (exit {owner.returncode}): {owner.stderr.strip().splitlines()[-1]} |")
                continue
            m = json.loads((out / "run" / "metrics.json").read_text())
            tr = compare(lock.timeseries, Timeseries.read_csv(out / "run" / "timeseries.csv"))
            t = m["transport"]
            plant = m["nodes"]["plant_simulator"]
            held = plant.get("held_command_steps")
            print(f"| {label} | {tr.max_abs_dp_g:.4f} | {tr.std_ratio:.2f} | {sum(t['missed_deadlines'].values())} "
                  f"| {m['nodes']['pll_estimator'].get('relocks')} | {held} "
                  f"| {sum(sum(b.values()) for b in t.get('lost_on_link', {}).values())} "
                  f"| {sum(t['recorder']['lost'].values())} | {'yes' if not tr.failures() else 'no'} "
                  f"| {'; '.join(m.get('degraded', {}).get('reasons', [])) or 'no'} |", flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
