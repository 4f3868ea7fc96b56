#!/usr/bin/env python3
"""Benchmark of the dds transport (a benchmark, not a test): prints

1. the sync-clock real-time factor of the 1 % load step (120 s; target >= 10x),
2. missed deadlines in the realtime clock at real-time factor 1 (120 s; target 0),
3. publish->receive latency p50/p99 of the plant measurement (realtime run; target p99 < 2 ms).

    python bench/dds.py                      # both runs, 120 s each (about 3 minutes)
    python bench/dds.py --duration 30        # shorter
    python bench/dds.py --only sync|realtime

Cyclone is pinned to loopback (as in the tests) unless CYCLONEDDS_URI is set; the domain is
ROS_DOMAIN_ID or one derived from the pid. Each run's folder (bag, metrics.json, logs/) is
kept under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# Cyclone DDS on loopback only: the configuration the package installs for users
LOOPBACK_URI = (Path(__file__).resolve().parent.parent / "config" / "cyclonedds-loopback.xml").as_uri()


def _fmt(x: float | None, unit: str = "", digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}{unit}"


def bench_sync(scenario: str, duration: float, out: Path) -> dict:
    from vshp_ros.orchestrator import RunRequest, run

    t0 = time.perf_counter()
    ref = run(RunRequest(scenario, out / "inproc", duration_s=duration, plots=False, overwrite=True))
    inproc_wall = time.perf_counter() - t0
    res = run(RunRequest(scenario, out / "sync", backend="dds", clock="sync", duration_s=duration, plots=False,
                         overwrite=True))
    t = res.metrics["transport"]
    worst = 0.0
    for name, col in ref.timeseries.cols.items():
        if isinstance(col, list) or name == "mpc_solve_ms":
            continue
        d = np.nanmax(np.abs(np.asarray(res.timeseries.cols[name], float) - np.asarray(col, float)))
        worst = max(worst, float(d))
    print(f"\n== sync clock: {scenario}, {duration:.0f} s simulated, {t['processes']} processes")
    print(f"  real-time factor (ticks phase)      {t['simulated_per_wall']:.1f}x   (target >= 10x)")
    print(f"  real-time factor (incl. start-up)   {duration / res.wall_s:.1f}x   "
          f"(start-up {t['start_up_s']:.1f} s, ticks {t['run_wall_s']:.1f} s)")
    print(f"  in-process lockstep, same machine   {duration / inproc_wall:.1f}x")
    print(f"  largest difference to lockstep      {worst:.3g}   (mpc_solve_ms excluded: a wall-clock figure)")
    print(f"  sync timeouts                       {sum(t['sync_timeouts'].values())}")
    print(f"  samples lost by the recorder        {sum(t['recorder']['lost'].values())}")
    for name, node in res.metrics["nodes"].items():
        st = node["step_time_ms"]
        print(f"  {name:18s} step p50 {_fmt(st['p50'], ' ms')}  p99 {_fmt(st['p99'], ' ms')}  "
              f"waited {node['sync']['wait_s']:.1f} s  cpu {_fmt(node.get('cpu_s'), ' s', 1)}")
    return {"rtf_ticks": t["simulated_per_wall"], "rtf_total": duration / res.wall_s,
            "rtf_inproc": duration / inproc_wall, "max_abs_diff": worst, "out": str(res.out)}


def bench_realtime(scenario: str, duration: float, rtf: float, out: Path) -> dict:
    from vshp_ros.orchestrator import RunRequest, run

    res = run(RunRequest(scenario, out / "realtime", backend="dds", clock="realtime", duration_s=duration,
                         realtime_factor=rtf, plots=False, overwrite=True))
    t = res.metrics["transport"]
    missed = sum(t["missed_deadlines"].values())
    print(f"\n== realtime clock: {scenario}, {duration:.0f} s at real-time factor {rtf:g}")
    print(f"  missed deadlines                    {missed}   (target 0) {t['missed_deadlines']}")
    for name, node in res.metrics["nodes"].items():
        st, late = node["step_time_ms"], node["start_lateness_ms"]
        print(f"  {name:18s} steps {node['steps']:6d}  missed {node['missed_deadlines']:3d}  "
              f"skipped {node['skipped_ticks']:3d}  step p99 {_fmt(st['p99'], ' ms')}  "
              f"timer lateness p99 {_fmt(late['p99'], ' ms')}")
    lat = t["latency_ms"].get("/vshp/plant/measurement", {})
    print("  publish->receive latency of /vshp/plant/measurement (target p99 < 2 ms):")
    for name, s in lat.items():
        print(f"    at {name:18s} p50 {_fmt(s['p50'], ' ms')}  p99 {_fmt(s['p99'], ' ms')}  max {_fmt(s['max'], ' ms')}"
              f"  ({s['n']} samples)")
    return {"missed": missed, "latency": lat, "out": str(res.out)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="load-step-1pct")
    ap.add_argument("--duration", type=float, default=120.0, help="simulated seconds of each run (default 120)")
    ap.add_argument("--rtf", type=float, default=1.0, help="real-time factor of the realtime run (default 1)")
    ap.add_argument("--only", choices=("sync", "realtime"))
    ap.add_argument("--out", help="keep the runs here (default: a temporary folder)")
    ap.add_argument("--json", help="also write the figures as JSON here")
    args = ap.parse_args()
    os.environ.setdefault("CYCLONEDDS_URI", LOOPBACK_URI)
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vshp-bench-dds-"))
    print(f"dds bench: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}, "
          f"ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, runs in {out}")
    figures = {}
    if args.only in (None, "sync"):
        figures["sync"] = bench_sync(args.scenario, args.duration, out)
    if args.only in (None, "realtime"):
        figures["realtime"] = bench_realtime(args.scenario, args.duration, args.rtf, out)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
