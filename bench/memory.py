"""Peak memory of a run at 1x and 10x a duration (issue 8 item 7, issue 17 item 6).

    .venv/bin/python bench/memory.py                                  # dds sync, 20 s and 200 s
    .venv/bin/python bench/memory.py --backend inproc --durations 120 1200
    .venv/bin/python bench/memory.py --scenario gen-trip-pid --durations 30 300

Each run is a fresh `vshp run SCENARIO --backend B --clock sync --duration D --no-plots -q`
process. Printed per run: the peak resident set size of the orchestrator itself (the process
that turns the bag into timeseries.csv and metrics.json after a distributed run; its own
ru_maxrss, not its children's), the largest node process (RUSAGE_CHILDREN), the bag's size
and the wall time; then, for a distributed run, the peak RSS of `vshp results BAG --out DIR`
turning the same bag into results again on its own. Last, the growth per simulated hour.
The bag is streamed (one MCAP chunk and REORDER_WINDOW_S of messages at a time), so the
peaks should not grow with the duration beyond the timing summaries' one-hour windows. Set
PYTHONPATH to measure another checkout of vshp_ros with the same command (one without
`vshp results` skips that column).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# runs `vshp ...` and reports its own peak RSS and its largest child's on stderr
WRAPPER = """
import resource, sys
from vshp_ros.cli import main
try:
    rc = main(sys.argv[1:])
finally:
    print("BENCH_MAXRSS_KB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
          resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr)
sys.exit(rc)
"""


def vshp(args: list[str]) -> tuple[float, float, float]:
    """(own peak RSS MB, largest child's MB, wall s) of one `vshp` command."""
    cmd = [sys.executable, "-c", WRAPPER, *args]
    start = time.perf_counter()
    # from outside any checkout: `python -c` puts the working folder first on sys.path, which
    # would take the package from there instead of PYTHONPATH's
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - start
    marks = [ln.split() for ln in proc.stderr.splitlines() if ln.startswith("BENCH_MAXRSS_KB")]
    if proc.returncode != 0 or not marks:
        raise SystemExit(f"vshp {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    own, child = int(marks[-1][1]), int(marks[-1][2])
    return own / 1024.0, child / 1024.0, wall  # Linux: ru_maxrss in KiB


def has_results_command() -> bool:
    code = "import sys; from vshp_ros.cli import parser; parser().parse_args(['results', '--help'])"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, cwd=tempfile.gettempdir()).returncode == 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="load-step-1pct")
    p.add_argument("--backend", default="dds", choices=("inproc", "dds", "rclpy"))
    p.add_argument("--durations", type=float, nargs="+", default=[20.0, 200.0], metavar="S")
    args = p.parse_args()
    results = args.backend != "inproc" and has_results_command()
    package = subprocess.run([sys.executable, "-c", "import vshp_ros; print(vshp_ros.__path__[0])"], text=True,
                             capture_output=True, cwd=tempfile.gettempdir()).stdout.strip()
    print(f"measuring {package}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="vshp-memory-") as tmp:
        for i, d in enumerate(args.durations):
            out = Path(tmp) / f"run{i}"
            own, child, wall = vshp(["run", args.scenario, "--backend", args.backend, "--clock", "sync",
                                     "--duration", repr(d), "--no-plots", "-q", "--out", str(out)])
            bag_mb = sum(f.stat().st_size for f in (out / "bag").glob("*")) / 1e6 if (out / "bag").exists() else 0.0
            line = (f"{args.scenario} ({args.backend} sync): {d:7.0f} s simulated  orchestrator peak RSS {own:7.1f} MB"
                    f"  largest node {child:7.1f} MB  bag {bag_mb:6.1f} MB  wall {wall:6.1f} s")
            res = None
            if results:
                res, _, res_wall = vshp(["results", str(out / "bag"), "--out", str(Path(tmp) / f"res{i}"),
                                         "--no-plots"])
                line += f"  | vshp results: peak RSS {res:6.1f} MB, {res_wall:5.1f} s"
            rows.append((d, own, res))
            print(line, flush=True)
            shutil.rmtree(out, ignore_errors=True)
    (d0, r0, s0), (d1, r1, s1) = rows[0], rows[-1]
    if d1 > d0:
        print(f"orchestrator growth: {r1 - r0:+.1f} MB over {d1 - d0:.0f} s = "
              f"{(r1 - r0) / (d1 - d0) * 3600:+.1f} MB per simulated hour")
        if s0 is not None and s1 is not None:
            print(f"vshp results growth: {s1 - s0:+.1f} MB over {d1 - d0:.0f} s = "
                  f"{(s1 - s0) / (d1 - d0) * 3600:+.1f} MB per simulated hour")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
