#!/usr/bin/env python3
"""Benchmark of the rclpy backend next to the dds backend (a benchmark, not a test): in one run
it prints, for the same scenario and duration,

- the real-time factor of the sync clock (ticks phase: tick 0 to the last commands, and with
  start-up), target for rclpy >= 3x;
- missed deadlines of the realtime clock at real-time factor 1 (target 0);
- each run's largest difference to the in-process lockstep run, and each node's CPU time.

    source /opt/ros/jazzy/env.sh && source <ws>/install/setup.bash
    python bench/rclpy.py                    # 20 s simulated per run, four runs
    python bench/rclpy.py --duration 60 --only sync

Each run is a `vshp run` child process, so this process loads neither rclpy nor cyclonedds
(they must never share a process). Cyclone is kept on loopback unless CYCLONEDDS_URI is set;
the domain is ROS_DOMAIN_ID or one derived from the pid. The machine's load average is printed:
figures on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def _table(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    out = {}
    for col in rows[0]:
        try:
            out[col] = np.array([float(r[col]) for r in rows])
        except ValueError:
            continue
    return out


def _run(scenario: str, duration: float, out: Path, backend: str, clock: str = "sync") -> tuple[dict, float]:
    cmd = [sys.executable, "-m", "vshp_ros.cli", "run", scenario, "--duration", str(duration), "--out", str(out),
           "--overwrite", "--no-plots", "-q", "--backend", backend, "--clock", clock]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=REPO)
    return json.loads((out / "metrics.json").read_text()), time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="load-step-1pct")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of each run (default 20)")
    ap.add_argument("--only", choices=("sync", "realtime"))
    ap.add_argument("--backends", default="rclpy,dds", help="comma-separated (default rclpy,dds)")
    ap.add_argument("--out", help="keep the runs here (default: a temporary folder)")
    args = ap.parse_args()
    os.environ.setdefault("CYCLONEDDS_URI", (REPO / "config" / "cyclonedds-loopback.xml").as_uri())
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vshp-bench-rclpy-"))
    print(f"rclpy bench: {args.scenario}, {args.duration:g} s simulated per run, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}, ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, runs in {out}")
    _run(args.scenario, args.duration, out / "inproc", "inproc")
    ref = _table(out / "inproc" / "timeseries.csv")
    clocks = [c for c in ("sync", "realtime") if args.only in (None, c)]
    print(f"\n{'backend':8s} {'clock':9s} {'RTF ticks':>9s} {'RTF total':>9s} {'missed':>6s} {'timeouts':>8s} "
          f"{'max diff':>9s}  cpu s per node")
    for clock in clocks:
        for backend in args.backends.split(","):
            folder = out / f"{backend}-{clock}"
            metrics, wall = _run(args.scenario, args.duration, folder, backend, clock)
            t = metrics["transport"]
            ts = _table(folder / "timeseries.csv")
            diff = max(float(np.nanmax(np.abs(ts[c] - ref[c]))) for c in ref if c != "mpc_solve_ms" and c in ts)
            rtf = t.get("simulated_per_wall")
            cpu = t.get("cpu_s") or {n: e.get("cpu_s") for n, e in metrics.get("nodes", {}).items()}
            cpu_text = " ".join(f"{n.split('_')[0]} {v:.1f}" for n, v in cpu.items() if v is not None)
            print(f"{backend:8s} {clock:9s} {'n/a' if rtf is None else f'{rtf:.2f}x':>9s} "
                  f"{args.duration / wall:8.2f}x {sum(t['missed_deadlines'].values()):6d} "
                  f"{sum(t['sync_timeouts'].values()):8d} {diff:9.2g}  {cpu_text}")
    print(f"\nload average now {os.getloadavg()[0]:.2f}. Targets: rclpy sync >= 3x (ticks); realtime at factor 1 "
          f"with 0 missed deadlines; sync max diff 0 (lockstep numbers; realtime differs by design).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
