"""Guide vane servo: eq. (1) and the end stops and rate limiter of its reference."""

from __future__ import annotations

from collections import deque

from .timebase import TIME_TOL_S


def guide_vane_rate(g: float, g_ref: float, t_g_s: float) -> float:
    """Eq. (1): dg/dt = (g* - g)/T_G."""
    return (g_ref - g) / t_g_s


class ServoReferenceGuard:
    """What the servo applies of a requested g*, whatever arrives: the end stops [g_min, g_max]
    and the rate limit of Table I (dg_max per window_s, the paper's 0.04 per 0.2 s): any two
    applied values less than window_s apart differ by at most dg_max = rate_max * window_s.
    A request beyond the rate is rate-limited (it is reached over the next windows), never
    rejected. A controller within the limits (the MPC's 0.04 steps 0.2 s apart, the PID's
    0.2 pu/s) passes unchanged, so the limiter is invisible in normal operation."""

    def __init__(self, g_min: float, g_max: float, rate_max_per_s: float, window_s: float, g_0: float):
        self.g_min, self.g_max = g_min, g_max
        self.dg_max, self.window_s = rate_max_per_s * window_s, window_s
        self.history: deque[tuple[float, float]] = deque()
        self.g_ref = min(g_max, max(g_min, g_0))  # in force until the first apply(), which it limits
        self.range_limited = 0  # applications clipped by an end stop
        self.rate_limited = 0  # applications held back by the rate limit

    def apply(self, t: float, g_wanted: float) -> float:
        """The g* applied from time t on for the request g_wanted."""
        g = min(self.g_max, max(self.g_min, g_wanted))
        self.range_limited += g != g_wanted
        hist = self.history  # (time applied, value), once per call
        if not hist:
            hist.append((t, self.g_ref))
        while hist and t - hist[0][0] >= self.window_s - TIME_TOL_S:
            hist.popleft()
        if hist:
            values = [v for _, v in hist]
            lo, hi = max(values) - self.dg_max, min(values) + self.dg_max
            limited = min(hi, max(lo, g))
            self.rate_limited += limited != g
            g = limited
        hist.append((t, g))
        self.g_ref = g
        return g
