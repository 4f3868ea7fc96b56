"""Supervision of the MPC by the unit's local governor (issue 14): who is in control.

As in a governor cabinet, the local PI governor is always there and owns the applied
setpoint; the MPC is supervisory and is passed through while it is healthy. Control passes to
the governor ("fallback") when the MPC's setpoints or its diagnostics are older than the
timeout, or after `max_failed` consecutive MPC steps that were not fresh, in-time solutions
(MpcDiagnostics.status other than "solved..."); it returns to the MPC only after the MPC has
been healthy (fresh setpoints and diagnostics, every step solved) for `healthy_s`.

`AppliedRateGuard` keeps the g* rate limit of Table I across every switch: the applied g*
moves at most rate x (time since the g* in force was set) from it, whoever requests it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..models.servo import WindowExtremes
from ..models.timebase import REL_TOL, TIME_TOL_S

MPC, FALLBACK = "mpc", "fallback"


@dataclass(frozen=True)
class Transfer:
    """One change of control: `to` is "fallback" or "mpc"."""

    t: float
    to: str
    reason: str  # "setpoints_stale" | "diagnostics_stale" | "failed_solves" | "healthy"
    value: float  # the age (s), the failed steps, or the healthy time (s)
    limit: float

    def describe(self) -> str:
        if self.to == FALLBACK:
            what = {"setpoints_stale": f"MPC setpoints {self.value:.3f} s old (limit {self.limit:.3g} s)",
                    "diagnostics_stale": f"MPC diagnostics {self.value:.3f} s old (limit {self.limit:.3g} s)",
                    "failed_solves": f"{self.value:.0f} consecutive failed, late or stale MPC steps "
                                     f"(limit {self.limit:.0f})"}[self.reason]
            return f"t = {self.t:.3f} s: the local governor takes control: {what}"
        return f"t = {self.t:.3f} s: control back to the MPC, healthy for {self.value:.3f} s"


class Supervisor:
    """Decides who is in control at each governor step (pure logic, no messages)."""

    def __init__(self, timeout_s: float, max_failed: int, healthy_s: float, t_start: float = 0.0,
                 enabled: bool = True):
        self.timeout_s, self.max_failed, self.healthy_s = timeout_s, max_failed, healthy_s
        self.enabled = enabled  # False: never take control (the MPC passed through only)
        self.mode = MPC  # the MPC is given the timeout from the start to publish its first setpoint
        self.t_start = t_start
        self.failed_in_row = 0
        self._last_diag_ns: int | None = None
        self.healthy_since: float | None = None
        self.transfers: list[Transfer] = []
        self.t_fallback_s = 0.0  # time spent in fallback so far
        self._t_prev: float | None = None

    def diagnostics(self, stamp_ns: int, status: str) -> None:
        """An MPC diagnostics message (counted once per stamp)."""
        if self._last_diag_ns is not None and stamp_ns <= self._last_diag_ns:
            return
        self._last_diag_ns = stamp_ns
        if status.startswith("solved"):
            self.failed_in_row = 0
        else:
            self.failed_in_row += 1
            self.healthy_since = None

    def problem(self, t: float, sp_stamp_s: float | None,
                diag_stamp_s: float | None) -> tuple[str, float, float] | None:
        """Why the MPC cannot be in control at t, as (reason, value, limit), or None."""
        sp_age = t - (sp_stamp_s if sp_stamp_s is not None else self.t_start)
        if sp_age > self.timeout_s + TIME_TOL_S:
            return "setpoints_stale", sp_age, self.timeout_s
        diag_age = t - (diag_stamp_s if diag_stamp_s is not None else self.t_start)
        if diag_age > self.timeout_s + TIME_TOL_S:
            return "diagnostics_stale", diag_age, self.timeout_s
        if self.failed_in_row >= self.max_failed:
            return "failed_solves", float(self.failed_in_row), float(self.max_failed)
        return None

    def update(self, t: float, sp_stamp_s: float | None, diag_stamp_s: float | None) -> Transfer | None:
        """Who is in control from t on; the transfer made at t, if any."""
        if self._t_prev is not None and self.mode == FALLBACK:
            self.t_fallback_s += t - self._t_prev
        self._t_prev = t
        bad = self.problem(t, sp_stamp_s, diag_stamp_s)
        transfer = None
        if self.mode == MPC:
            if bad is not None and self.enabled:
                transfer = Transfer(t, FALLBACK, *bad)
        elif bad is not None or self.failed_in_row:
            self.healthy_since = None
        else:
            if self.healthy_since is None:
                self.healthy_since = t
            if t - self.healthy_since >= self.healthy_s - TIME_TOL_S:
                transfer = Transfer(t, MPC, "healthy", t - self.healthy_since, self.healthy_s)
        if transfer is not None:
            self.mode = transfer.to
            self.healthy_since = None
            self.transfers.append(transfer)
        return transfer


class AppliedRateGuard:
    """The g* rate limit of Table I on the applied setpoint, across every switch: a new g* may
    differ from the one in force by at most rate x (time since that one was set), and any two
    applied values less than `window_s` apart by at most rate x window_s (models/servo.py's
    rule). A value at a limit (within REL_TOL) passes unchanged, so the MPC's 0.04 steps 0.2 s
    apart and the PI's 0.2 pu/s ramps pass as they are."""

    def __init__(self, rate_max_per_s: float, window_s: float):
        self.rate, self.window_s = rate_max_per_s, window_s
        self.window = WindowExtremes(window_s)  # the g applied within the window
        self.set_at: tuple[float, float] | None = None  # (t, g): when the g* in force was set
        self.limited = 0

    def apply(self, t: float, g_wanted: float) -> float:
        t = round(t * 1e9) * 1e-9  # the header stamp's time: what a rate check of the messages sees
        g = g_wanted
        if self.set_at is not None:
            t_set, g_set = self.set_at
            step = self.rate * max(t - t_set, 0.0)
            if abs(g - g_set) > step * (1 + REL_TOL):  # beyond the limit: to just inside it
                g = g_set + math.copysign(step * (1 - REL_TOL), g - g_set)
        win = self.window
        win.expire(t)
        if win:
            lo_v, hi_v = win.min(), win.max()
            dg = self.rate * self.window_s
            if max(hi_v, g) - min(lo_v, g) > dg * (1 + REL_TOL):
                g = min(lo_v + dg * (1 - REL_TOL), max(hi_v - dg * (1 - REL_TOL), g))
        self.limited += g != g_wanted
        win.append(t, g)
        if self.set_at is None or g != self.set_at[1]:
            self.set_at = (t, g)
        return g
