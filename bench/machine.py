"""What the machine itself took from a benchmark (imported by bench/realtime.py and
bench/wakeup.py): the CPU time the hypervisor gave to other guests ("steal", /proc/stat), which
no priority inside this machine can win back, and this thread's wait on the guest's own run
queue (/proc/thread-self/schedstat)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

STAT = Path("/proc/stat")
SCHEDSTAT = Path("/proc/thread-self/schedstat")


@dataclass(frozen=True)
class CpuTimes:
    """The all-CPU line of /proc/stat, in clock ticks (USER_HZ, 100 a second on Linux)."""

    total: int
    steal: int

    @classmethod
    def now(cls) -> CpuTimes | None:
        """None where /proc/stat has no steal column (not Linux, or a kernel before 2.6.11)."""
        try:
            fields = STAT.read_text().split("\n", 1)[0].split()
        except OSError:
            return None
        if fields[0] != "cpu" or len(fields) < 9:
            return None
        ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
        return cls(total=sum(ticks), steal=ticks[7])


def steal_pct(before: CpuTimes | None, after: CpuTimes | None) -> float | None:
    """Percent of all CPUs' time between the two snapshots that the hypervisor gave elsewhere."""
    if before is None or after is None or after.total <= before.total:
        return None
    return 100.0 * (after.steal - before.steal) / (after.total - before.total)


def run_delay_ns() -> int | None:
    """Nanoseconds this thread has waited on a run queue of this machine so far (schedstat)."""
    try:
        return int(SCHEDSTAT.read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None
