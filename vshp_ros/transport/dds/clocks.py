"""The two clocks of the dds transport (docs/architecture.md §4).

sync:     the plant is the time master: it steps tick k once the commands owed at t_(k-1)
          are in, and publishes /clock and its outputs stamped t_k; every other node steps
          its due ticks in order, each once the messages its producers owe are in (see
          transport/schedule.py). The result equals the in-process lockstep run; as fast as the
          processes allow.
realtime: wall clock times a real-time factor from a common start; each node steps on its
          own free-running timer (with a small phase by dataflow order, see phase_s) with the
          newest inputs and never waits for anyone. A step
          that ends after the node's next due time is a missed deadline; ticks a late node
          can no longer make are skipped (and counted). The common start comes as a
          wall-clock (epoch) time, the only clock processes share; each process converts it
          to its monotonic clock once and times every step on that, so a step of the
          system clock (NTP, a VM resync: one of about 13 s was seen here in a test run, and
          the wall clock ran 0.5 % off the monotonic one for minutes) does not make every
          node skip seconds of ticks at once.
"""

from __future__ import annotations

import math
import time

from ..realtime import involuntary_switches, miss_cause
from .runner import NodeRunner


def run_sync(r: NodeRunner, n_ticks: int) -> bool:
    """Step ticks 0..n_ticks that are due; False if stopped early."""
    for k in range(0, n_ticks + 1, r.node.period_ticks):
        if r.stopping:
            return False
        r.barrier(k)
        if r.stopping:
            return False
        r.deliver(k)
        r.step(k)
        r.idle(None)  # /diagnostics once a second of wall time
    return True


def _wait_until(r: NodeRunner, when: float) -> None:
    """Take inputs as they come until monotonic time `when` (first, if there is time:
    garbage collection and /diagnostics, NodeRunner.idle)."""
    r.idle(when)
    while not r.stopping:
        left = when - time.monotonic()
        if left <= 0:
            break
        r.wait(left)
        r.drain()
    r.drain()


#: realtime timer phases, as fractions of a tick: the plant (first in the dataflow order) at 0,
#: the others spread from FIRST_PHASE to LAST_PHASE in dataflow order. The fast loop
#: plant -> pll_estimator -> vsg_controller -> plant has three hops per tick; these fractions
#: give each about a third of the tick (3, 3 and 4 ms at 10 ms), where the earlier phases
#: (1 ms for the first hop) let the estimator miss the plant's sample of the tick at ordinary
#: DDS latencies under load (p99 about 4 ms on a loaded 2-core machine).
FIRST_PHASE, LAST_PHASE = 0.3, 0.6


def phase_s(r: NodeRunner) -> float:
    """A node's timer phase in the realtime clock (see FIRST_PHASE): nodes due at the same tick
    do not all wake at once, and a consumer tends to find its producer's message of the same
    tick. Still free-running: nobody waits for anybody."""
    names = [s.name for s in r.schedule.nodes]
    if r.node.name not in names:
        return 0.0
    i, n = names.index(r.node.name), len(names)
    if i == 0:
        return 0.0
    frac = FIRST_PHASE if n <= 2 else FIRST_PHASE + (LAST_PHASE - FIRST_PHASE) * (i - 1) / (n - 2)
    return frac * r.tick_s


#: a node whose start is this much (simulated seconds) past the common start joins the running
#: run at the tick then due (a restarted node, issue 14 item 3) instead of stepping tick 0 and
#: skipping; an ordinary start is before t0 (timeouts.REALTIME_START_DELAY_S)
REJOIN_AFTER_S = 1.0


def run_realtime(r: NodeRunner, n_ticks: int, t0_wall: float, rtf: float = 1.0,
                 phase: float | None = None) -> bool:
    """Step due ticks 0..n_ticks at t0_wall + (t_k + phase) / rtf; False if stopped early."""
    if not rtf > 0:
        raise ValueError(f"real-time factor must be positive, got {rtf}")
    period = r.node.period_ticks
    tick_wall = r.tick_s / rtf
    # the shared epoch start on this process's monotonic clock (see the module docstring)
    t0_mono = t0_wall + time.monotonic() - time.time()
    r.time.start(t0_mono, rtf)  # the node's time for the stamp checks (binding.RealtimeClock)
    t0 = t0_mono + (phase_s(r) if phase is None else phase) / rtf
    k = 0
    late = (time.monotonic() - t0) * rtf  # simulated seconds
    first = bool(r.schedule.nodes) and r.schedule.nodes[0].name == r.node.name  # the plant: never restarted
    if late > REJOIN_AFTER_S and not first:  # started after the run began (a restart): join at the tick now due
        k = min(math.ceil(late / (period * r.tick_s)) * period, n_ticks - n_ticks % period)
        r.joined_at_tick = k
    while k <= n_ticks:
        due = t0 + k * tick_wall
        _wait_until(r, due)
        if r.stopping:
            return False
        start = time.monotonic()
        gc_ms, switches = r.gc_ms(), involuntary_switches()
        r.lateness_ms.append((start - due) * 1e3)
        r.deliver(None)
        r.step(k)
        end = time.monotonic()
        if end > due + period * tick_wall:
            r.missed_deadlines += 1
            cause = miss_cause((start - due) * 1e3, r.gc_ms() - gc_ms, involuntary_switches() > switches,
                               period * tick_wall * 1e3)
            r.miss_causes[cause] = r.miss_causes.get(cause, 0) + 1
            if len(r.missed_at) < 50:
                r.missed_at.append((k, round((end - due) * 1e3, 3), cause))
        nxt = k + period
        now_k = math.floor((end - t0) / tick_wall)
        if now_k > nxt:  # too late for one or more due ticks: skip to the current one
            skip_to = min(now_k - now_k % period, n_ticks - n_ticks % period)
            if skip_to > nxt:
                r.skipped_ticks += (skip_to - nxt) // period
                nxt = skip_to
        k = nxt
    return True
