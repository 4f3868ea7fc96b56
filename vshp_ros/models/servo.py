"""Guide vane servo: eq. (1) and the end stops and rate limiter of its reference."""

from __future__ import annotations

from collections import deque

from .timebase import TIME_TOL_S


def guide_vane_rate(g: float, g_ref: float, t_g_s: float) -> float:
    """Eq. (1): dg/dt = (g* - g)/T_G."""
    return (g_ref - g) / t_g_s


class WindowExtremes:
    """The smallest and the largest of the values appended at times t_i with t - t_i <
    window_s - TIME_TOL_S (the rate limiters' window), kept as two monotonic deques: each value
    is added and dropped once, where a scan of the window would read all of it every call."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._lo: deque[tuple[float, float]] = deque()  # (t, v): v rising, the window's min first
        self._hi: deque[tuple[float, float]] = deque()  # (t, v): v falling, the window's max first

    def __bool__(self) -> bool:
        """Whether any value is in the window (the newest is in both deques)."""
        return bool(self._hi)

    def expire(self, t: float) -> None:
        """Drop the values that have left the window at time t."""
        edge = self.window_s - TIME_TOL_S
        for q in (self._lo, self._hi):
            while q and t - q[0][0] >= edge:
                q.popleft()

    def append(self, t: float, v: float) -> None:
        lo, hi = self._lo, self._hi
        while lo and lo[-1][1] >= v:  # never the min again while v is in the window
            lo.pop()
        lo.append((t, v))
        while hi and hi[-1][1] <= v:
            hi.pop()
        hi.append((t, v))

    def min(self) -> float:
        return self._lo[0][1]

    def max(self) -> float:
        return self._hi[0][1]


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
        self.window = WindowExtremes(window_s)  # the values applied within the window
        self.g_ref = min(g_max, max(g_min, g_0))  # in force until the first apply(), which it limits
        self.range_limited = 0  # applications clipped by an end stop
        self.rate_limited = 0  # applications held back by the rate limit

    def apply(self, t: float, g_wanted: float) -> float:
        """The g* applied from time t on for the request g_wanted."""
        g = min(self.g_max, max(self.g_min, g_wanted))
        self.range_limited += g != g_wanted
        win = self.window  # (time applied, value), once per call
        if not win:
            win.append(t, self.g_ref)
        win.expire(t)
        if win:
            lo, hi = win.max() - self.dg_max, win.min() + self.dg_max
            limited = min(hi, max(lo, g))
            self.rate_limited += limited != g
            g = limited
        win.append(t, g)
        self.g_ref = g
        return g
