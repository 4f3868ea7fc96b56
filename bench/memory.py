"""Peak memory of an in-process run at 1x and 10x a duration (issue 8, item 7).

    .venv/bin/python bench/memory.py                       # load-step-1pct, 120 s and 1200 s
    .venv/bin/python bench/memory.py --scenario gen-trip-pid --durations 60 600

Each run is a fresh `vshp run SCENARIO --duration D --no-plots -q` process; its peak resident
set size (ru_maxrss from wait4) and wall time are printed, then the growth per simulated hour.
Results stream to timeseries.csv and the metrics are folded in as they come, so the peak
should not grow with the duration beyond the timing summaries' one-hour windows. Set PYTHONPATH to measure another
checkout of vshp_ros with the same command.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def peak_rss_mb(scenario: str, duration_s: float, out: Path) -> tuple[float, float]:
    cmd = [sys.executable, "-m", "vshp_ros.cli", "run", scenario, "--duration", repr(duration_s), "--no-plots",
           "-q", "--out", str(out)]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{err}")
    return usage.ru_maxrss / 1024.0, wall  # Linux: ru_maxrss in KiB


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="load-step-1pct")
    p.add_argument("--durations", type=float, nargs="+", default=[120.0, 1200.0], metavar="S")
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="vshp-memory-") as tmp:
        for i, d in enumerate(args.durations):
            rss, wall = peak_rss_mb(args.scenario, d, Path(tmp) / f"run{i}")
            rows.append((d, rss, wall))
            print(f"{args.scenario}: {d:8.0f} s simulated  peak RSS {rss:7.1f} MB  wall {wall:6.1f} s", flush=True)
    (d0, r0, _), (d1, r1, _) = rows[0], rows[-1]
    if d1 > d0:
        per_hour = (r1 - r0) / (d1 - d0) * 3600
        print(f"growth: {r1 - r0:+.1f} MB over {d1 - d0:.0f} s = {per_hour:+.1f} MB per simulated hour")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
