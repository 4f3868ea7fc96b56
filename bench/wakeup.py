#!/usr/bin/env python3
"""Timer wake-up latency of this machine, without DDS or a node (a benchmark, not a test): a
loop that sleeps until each 10 ms deadline, as the realtime clock does, and how late it woke,
at normal priority and (where the OS allows) at SCHED_FIFO. It separates the OS scheduler's
share of a late step from the node's own (bench/realtime.py reports both per node), and tells
a late wake-up during which the hypervisor ran another guest (the machine's steal counter
moved, bench/machine.py) from one queued behind this machine's own work.

    python bench/wakeup.py                  # 20 s at each priority
    python bench/wakeup.py --seconds 60 --rt-priority 50
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import CpuTimes, run_delay_ns, steal_pct


@dataclass
class Wakeups:
    """Per wake-up: how late (ms), whether the machine's steal counter moved since the one
    before (the hypervisor ran another guest on a CPU of this machine meanwhile), and how long
    this thread waited on this machine's own run queue since the one before (ms)."""

    late_ms: list[float] = field(default_factory=list)
    stolen: list[bool] = field(default_factory=list)
    queued_ms: list[float] = field(default_factory=list)
    steal_pct: float | None = None


def lateness_ms(seconds: float, period_s: float) -> Wakeups:
    w = Wakeups()
    first = cpu = CpuTimes.now()
    queued = run_delay_ns()
    t0 = time.monotonic() + period_s
    for k in range(int(seconds / period_s)):
        due = t0 + k * period_s
        left = due - time.monotonic()
        if left > 0:
            time.sleep(left)
        w.late_ms.append((time.monotonic() - due) * 1e3)
        now, q = CpuTimes.now(), run_delay_ns()
        w.stolen.append(cpu is not None and now is not None and now.steal > cpu.steal)
        w.queued_ms.append((q - queued) * 1e-6 if q is not None and queued is not None else 0.0)
        cpu, queued = now, q
    w.steal_pct = steal_pct(first, cpu)
    return w


def line(label: str, w: Wakeups, period_s: float) -> str:
    import numpy as np

    a = np.asarray(w.late_ms)
    late = a > 0.5 * period_s * 1e3
    stolen = late & np.asarray(w.stolen)
    queued = late & ~stolen & (np.asarray(w.queued_ms) >= 0.5 * a)
    steal = "n/a" if w.steal_pct is None else f"{w.steal_pct:.1f} %"
    return (f"{label:22s} n {a.size:6d}  p50 {np.percentile(a, 50):6.3f} ms  p99 {np.percentile(a, 99):6.3f} ms  "
            f"max {a.max():7.2f} ms  later than half a period: {int(late.sum())} (steal counter moved: "
            f"{int(stolen.sum())}; else queued behind this machine's work: {int(queued.sum())}); "
            f"steal counter moved in {100 * np.mean(w.stolen):.0f} % of all wake-ups; steal over the loop {steal}")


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
