"""Short sync runs on the dds backend, repeated (issue 17 item 7): how many of N pass.

    python bench/short_sync.py [--runs 20] [--duration 0.05] [--scenario load-step-1pct]

Each run is `vshp run SCENARIO --backend dds --clock sync --duration D`; a run passes when it
exits 0. Prints each failure's last line of stderr, then "passed K of N" and the load average.
Set ROS_DOMAIN_ID and CYCLONEDDS_URI as for any dds run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--duration", type=float, default=0.05)
    p.add_argument("--scenario", default="load-step-1pct")
    args = p.parse_args()
    passed = 0
    walls = []
    with tempfile.TemporaryDirectory(prefix="vshp_short_") as tmp:
        for i in range(args.runs):
            out = Path(tmp) / f"run{i}"
            start = time.perf_counter()
            res = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "run", args.scenario, "--backend", "dds",
                                  "--clock", "sync", "--duration", repr(args.duration), "--out", str(out), "-q",
                                  "--no-plots"], capture_output=True, text=True)
            walls.append(time.perf_counter() - start)
            if res.returncode == 0:
                passed += 1
            else:
                last = (res.stderr.strip().splitlines() or ["(no stderr)"])[-1]
                print(f"run {i}: exit {res.returncode}: {last[:300]}")
    load = os.getloadavg()
    print(f"passed {passed} of {args.runs} ({args.duration} s sync, {args.scenario}); wall per run "
          f"{min(walls):.1f}-{max(walls):.1f} s; load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    return 0 if passed == args.runs else 1


if __name__ == "__main__":
    sys.exit(main())
