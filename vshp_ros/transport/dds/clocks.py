"""The two clocks of the dds transport (DESIGN.md §4).

sync:     the plant is the time master: it steps tick k once the commands owed at t_(k-1)
          are in, and publishes /clock and its outputs stamped t_k; every other node steps
          its due ticks in order, each once the messages its producers owe are in (see
          transport/schedule.py). The result equals the in-process lockstep run; as fast as the
          processes allow.
realtime: wall clock times a real-time factor from a common start; each node steps on its
          own free-running timer (with a small phase by dataflow order, see phase_s) with the
          newest inputs and never waits for anyone. A step
          that ends after the node's next due time is a missed deadline; ticks a late node
          can no longer make are skipped (and counted).
"""

from __future__ import annotations

import math
import time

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
    return True


def _wait_until(r: NodeRunner, wall: float) -> None:
    """Take inputs as they come until wall-clock time `wall`."""
    while not r.stopping:
        left = wall - time.time()
        if left <= 0:
            break
        r.wait(left)
        r.drain()
    r.drain()


def phase_s(r: NodeRunner) -> float:
    """A node's timer phase in the realtime clock: its place in the dataflow order times half
    a tick over the number of nodes (plant 0, pll 1 ms, ... with 5 nodes and a 10 ms tick),
    so nodes due at the same tick do not all wake at once and a consumer tends to find its
    producer's message of the same tick. Still free-running: nobody waits for anybody."""
    names = [s.name for s in r.schedule.nodes]
    if r.node.name not in names:
        return 0.0
    return names.index(r.node.name) * r.tick_s / (2 * len(names))


def run_realtime(r: NodeRunner, n_ticks: int, t0_wall: float, rtf: float = 1.0,
                 phase: float | None = None) -> bool:
    """Step due ticks 0..n_ticks at t0_wall + (t_k + phase) / rtf; False if stopped early."""
    if not rtf > 0:
        raise ValueError(f"real-time factor must be positive, got {rtf}")
    period = r.node.period_ticks
    tick_wall = r.tick_s / rtf
    r.t0_wall, r.rtf = t0_wall, rtf  # the node's time for the stamp checks (NodeRunner.now_ns)
    t0_wall += (phase_s(r) if phase is None else phase) / rtf
    k = 0
    while k <= n_ticks:
        due = t0_wall + k * tick_wall
        _wait_until(r, due)
        if r.stopping:
            return False
        start = time.time()
        r.lateness_ms.append((start - due) * 1e3)
        r.deliver(None)
        r.step(k)
        end = time.time()
        if end > due + period * tick_wall:
            r.missed_deadlines += 1
            if len(r.missed_at) < 50:
                r.missed_at.append((k, round((end - due) * 1e3, 3)))
        nxt = k + period
        now_k = math.floor((end - t0_wall) / tick_wall)
        if now_k > nxt:  # too late for one or more due ticks: skip to the current one
            skip_to = min(now_k - now_k % period, n_ticks - n_ticks % period)
            if skip_to > nxt:
                r.skipped_ticks += (skip_to - nxt) // period
                nxt = skip_to
        k = nxt
    return True
