#!/usr/bin/env python3
"""Timer wake-up latency of this machine, without DDS or a node (a benchmark, not a test): a
loop that sleeps until each 10 ms deadline, as the realtime clock does, and how late it woke,
at normal priority and (where the OS allows) at SCHED_FIFO. It separates the OS scheduler's
share of a late step from the node's own (bench/realtime.py reports both per node).

    python bench/wakeup.py                  # 20 s at each priority
    python bench/wakeup.py --seconds 60 --rt-priority 50
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def lateness_ms(seconds: float, period_s: float) -> list[float]:
    late = []
    t0 = time.monotonic() + period_s
    for k in range(int(seconds / period_s)):
        due = t0 + k * period_s
        left = due - time.monotonic()
        if left > 0:
            time.sleep(left)
        late.append((time.monotonic() - due) * 1e3)
    return late


def line(label: str, late: list[float], period_s: float) -> str:
    import numpy as np

    a = np.asarray(late)
    over = int((a > 0.5 * period_s * 1e3).sum())
    return (f"{label:22s} n {a.size:6d}  p50 {np.percentile(a, 50):6.3f} ms  p99 {np.percentile(a, 99):6.3f} ms  "
            f"max {a.max():7.2f} ms  later than half a period: {over}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--period", type=float, default=0.01, help="s (default 0.01, the tick)")
    ap.add_argument("--rt-priority", type=int, default=50, help="SCHED_FIFO priority for the second loop")
    args = ap.parse_args()
    from vshp_ros.errors import InputError
    from vshp_ros.transport.realtime import apply_rt_priority

    print(f"== timer wake-up lateness, {args.seconds:.0f} s of {args.period * 1e3:.0f} ms periods, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(line("normal priority", lateness_ms(args.seconds, args.period), args.period))
    try:
        apply_rt_priority(args.rt_priority)
    except InputError as err:
        print(f"SCHED_FIFO: not measured: {err}")
        return 0
    print(line(f"SCHED_FIFO {args.rt_priority}", lateness_ms(args.seconds, args.period), args.period))
    print(f"   load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
