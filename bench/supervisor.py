#!/usr/bin/env python3
"""Benchmark of the process supervisor (a benchmark, not a test): with N small Python children
(as many as a run's processes: 6 nodes and a recorder), prints

1. start until every child said VSHP_READY (Python start-up of N processes),
2. stop_all of children that obey STOP (the normal end),
3. stop_all of children that ignore SIGINT and SIGTERM, with sigterm/sigkill timeouts T: the
   concurrent stop takes about 2T, where one child after another would take about N x 2T,
4. the supervisor's own CPU time while following N running children for a while (its polling).

    python bench/supervisor.py                  # N = 7, T = 0.5 s
    python bench/supervisor.py -n 12 --timeout 1 --repeat 5
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from vshp_ros.transport.supervisor import Supervisor

OBEYS_STOP = ("import sys\nprint('VSHP_READY', flush=True)\n"
              "for line in sys.stdin:\n    if line.strip() == 'STOP':\n        sys.exit(0)\n")
STUBBORN = ("import signal, time\nfor s in (signal.SIGINT, signal.SIGTERM):\n    signal.signal(s, signal.SIG_IGN)\n"
            "print('VSHP_READY', flush=True)\nwhile True:\n    time.sleep(0.05)\n")


def one(n: int, script: str, folder: Path, **options) -> tuple[float, float, Supervisor]:
    sup = Supervisor(handle_sigterm=False, **options)
    t0 = time.perf_counter()
    for i in range(n):
        sup.start(f"child{i}", [sys.executable, "-c", script], folder / f"child{i}.log", protocol=True)
    sup.wait_ready()
    t1 = time.perf_counter()
    left = sup.stop_all()
    t2 = time.perf_counter()
    assert not left, left
    return t1 - t0, t2 - t1, sup


def follow_cpu(n: int, seconds: float, folder: Path) -> float:
    with Supervisor(handle_sigterm=False, stop_request="STOP") as sup:
        for i in range(n):
            sup.start(f"child{i}", [sys.executable, "-c", OBEYS_STOP], folder / f"f{i}.log", protocol=True)
        sup.wait_ready()
        end = time.monotonic() + seconds
        cpu0 = time.process_time()
        sup.follow(lambda: time.monotonic() > end, limit_s=seconds + 60.0)
        return (time.process_time() - cpu0) / seconds


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-n", type=int, default=7, help="children per run (default 7)")
    p.add_argument("--timeout", type=float, default=0.5, help="sigterm and sigkill timeout T, s (default 0.5)")
    p.add_argument("--repeat", type=int, default=3, help="runs of each case (default 3)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        ready, polite, stubborn = [], [], []
        for _ in range(args.repeat):
            r, s, _sup = one(args.n, OBEYS_STOP, folder, stop_request="STOP")
            ready.append(r)
            polite.append(s)
            _r, s, sup = one(args.n, STUBBORN, folder, sigterm_timeout_s=args.timeout, sigkill_timeout_s=args.timeout)
            assert all(c.returncode == -9 for c in sup.children)
            stubborn.append(s)
        cpu = follow_cpu(args.n, 5.0, folder)
    med = statistics.median
    print(f"load average {os.getloadavg()[0]:.2f}; {args.n} children, {args.repeat} runs each (median, max)")
    print(f"1. start until all ready:            {med(ready):.3f} s, {max(ready):.3f} s")
    print(f"2. stop_all, children obey STOP:      {med(polite):.3f} s, {max(polite):.3f} s")
    print(f"3. stop_all, children need SIGKILL:   {med(stubborn):.3f} s, {max(stubborn):.3f} s "
          f"(2T = {2 * args.timeout:.1f} s; one after another would be ~{args.n * 2 * args.timeout:.1f} s)")
    print(f"4. supervisor CPU while following:    {100 * cpu:.2f} % of one core")


if __name__ == "__main__":
    main()
