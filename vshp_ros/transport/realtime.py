"""Realtime hygiene for one node process (docs/architecture.md §4), for every transport: the
garbage collector kept out of the steps, the opt-in SCHED_FIFO priority with locked memory
(`--rt-priority N`), and the cause of each missed deadline.

- GC: after set-up everything alive is frozen (gc.freeze: never scanned again) and automatic
  collection is off; the clock loop collects in its idle time before a wait (`GcPolicy.idle`),
  only when the next step is far enough away, with Python's own generation thresholds. Every
  collection is timed (gc.callbacks), so a step that a pause made late is named.
- Priority: SCHED_FIFO for the process's main thread (threads it starts later inherit it) and
  mlockall (no page faults mid-step). Where the OS refuses (no root, no CAP_SYS_NICE/IPC_LOCK,
  no rtprio limit) it is a one-line InputError (exit 2), never a silent downgrade.
- Causes of a missed deadline (`miss_cause`): "gc_pause" (a collection ran inside the step),
  "late_wakeup" (the timer woke the node more than half a period late), "preempted" (the OS took
  the CPU away during the step: involuntary context switches), else "long_step".
"""

from __future__ import annotations

import ctypes
import gc
import os
import resource
import subprocess
import sys
import time
from typing import Any

from ..errors import InputError
from ..stats import Samples, summary

#: collect only when at least this much time is left before the next step (a young collection
#: of a node takes about 0.1 ms; a full one of what is not frozen, about 1-3 ms)
IDLE_GC_MIN_S = 0.002
FULL_GC_MIN_S = 0.005
GC_MODES = ("idle", "auto")
MISS_CAUSES = ("gc_pause", "late_wakeup", "preempted", "long_step")
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4


class GcPolicy:
    """The collector of one node process: "idle" (frozen start-up heap, collections only in the
    clock loop's idle time) or "auto" (Python's own, for comparison); timed either way."""

    def __init__(self, mode: str = "idle"):
        if mode not in GC_MODES:
            raise InputError(f"gc mode '{mode}': choose {' or '.join(GC_MODES)}")
        self.mode = mode
        self.pauses_ms = Samples()
        self.total_ms = 0.0  # all collections so far
        self.idle_collections = 0
        self._t: float | None = None

    def start(self) -> None:
        """After set-up: freeze what is alive; in "idle" mode, no automatic collection. The
        collections from here on are timed (not this first one, of the whole start-up heap)."""
        gc.collect()
        gc.freeze()
        if self._measure not in gc.callbacks:
            gc.callbacks.append(self._measure)
        if self.mode == "idle":
            gc.disable()

    def stop(self) -> None:
        gc.enable()
        if self._measure in gc.callbacks:
            gc.callbacks.remove(self._measure)

    def _measure(self, phase: str, _info: dict[str, Any]) -> None:
        if phase == "start":
            self._t = time.perf_counter()
        elif self._t is not None:
            ms = (time.perf_counter() - self._t) * 1e3
            self._t = None
            self.total_ms += ms
            self.pauses_ms.append(ms)

    def idle(self, left_s: float) -> None:
        """The clock loop has `left_s` before its next step: collect if a collection is due."""
        if self.mode != "idle" or left_s < IDLE_GC_MIN_S:
            return
        t0, t1, t2 = gc.get_threshold()
        c0, c1, c2 = gc.get_count()
        if c0 < t0:
            return
        gen = 0
        if c1 >= t1:
            gen = 1
            if c2 >= t2 and left_s >= FULL_GC_MIN_S:
                gen = 2
        gc.collect(gen)
        self.idle_collections += 1

    def report(self) -> dict[str, Any]:
        return {"mode": self.mode, "collections": self.pauses_ms.total, "idle_collections": self.idle_collections,
                "pause_ms": summary(self.pauses_ms), "total_ms": self.total_ms}


def involuntary_switches() -> int:
    """Times the OS took the CPU from this thread (Linux: RUSAGE_THREAD)."""
    who = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)
    return resource.getrusage(who).ru_nivcsw


def miss_cause(late_ms: float, gc_ms: float, preempted: bool, period_ms: float) -> str:
    """Why a step ended after its deadline (MISS_CAUSES)."""
    if gc_ms > 0.0:
        return "gc_pause"
    if late_ms > 0.5 * period_ms:
        return "late_wakeup"
    if preempted:
        return "preempted"
    return "long_step"


# -- SCHED_FIFO and mlockall ----------------------------------------------------------------------
def check_rt_priority(n: Any, flag: str = "--rt-priority") -> int:
    """A SCHED_FIFO priority: an integer in the OS's range (1..99 on Linux); 0 means off."""
    if isinstance(n, bool) or not isinstance(n, int):
        raise InputError(f"{flag} {n!r}: a SCHED_FIFO priority is an integer (0: off)")
    if n == 0:
        return 0
    if not hasattr(os, "sched_setscheduler"):
        raise InputError(f"{flag} {n}: this OS has no SCHED_FIFO (Linux only)")
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= n <= hi:
        raise InputError(f"{flag} {n}: a SCHED_FIFO priority is {lo}..{hi} (0: off)")
    return n


def apply_rt_priority(n: int, flag: str = "--rt-priority") -> None:
    """SCHED_FIFO at priority n and mlockall for this process, or a one-line InputError."""
    if check_rt_priority(n, flag) == 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(n))
    except OSError as err:
        raise InputError(f"{flag} {n}: the OS refused SCHED_FIFO ({err.strerror}); it needs root or "
                         f"CAP_SYS_NICE, or an rtprio limit (ulimit -r) of at least {n}") from None
    libc = ctypes.CDLL(None, use_errno=True)
    # MCL_ONFAULT (Linux 4.4): lock each page once it is touched, not every mapping now (the
    # libraries' and allocator arenas' untouched address space would be hundreds of MB per node)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) != 0 and libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        why = os.strerror(ctypes.get_errno())
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        raise InputError(f"{flag} {n}: the OS refused mlockall ({why}); it needs root or CAP_IPC_LOCK, "
                         "or a memlock limit (ulimit -l unlimited)")


def probe_rt_priority(n: int, flag: str = "--rt-priority") -> None:
    """Before any node starts: whether a process of this user may take SCHED_FIFO n and lock
    its memory (tried in a short child process); the one-line InputError if not."""
    if check_rt_priority(n, flag) == 0:
        return
    code = ("import sys\nfrom vshp_ros.transport.realtime import apply_rt_priority\n"
            "from vshp_ros.errors import InputError\n"
            f"try:\n    apply_rt_priority({n}, {flag!r})\nexcept InputError as e:\n    print(e); sys.exit(2)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    if res.returncode != 0:
        raise InputError(res.stdout.strip() or res.stderr.strip().splitlines()[-1])
