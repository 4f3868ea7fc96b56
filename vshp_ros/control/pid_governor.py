"""The paper's comparison controller, its "PID governor": here a PI speed governor of the guide
vane (proportional and integral terms, no derivative; after Reigstad & Uhlen 2019, "Variable
speed hydropower conversion and control"), on the speed error e = omega - omega*(P_g) with
omega* of eq. (8), the VSG's power reference held. The node keeps the paper's name,
pid_governor."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PidOutput:
    """One period of the PI governor."""

    g_ref: float  # guide vane reference g*, after rate and range limits
    error: float  # omega - omega*(P_g)
    omega_ref: float
    range_limited: bool
    rate_limited: bool
    integrating: bool  # false while anti-windup holds the integral


class PidGovernor:
    """A PI governor (the class keeps the node's name): g* = g_0 - (K_p e + K_i integral(e)),
    no derivative term. Overspeed (e > 0) closes the vane. g* is range
    limited to [g_min, g_max] and rate limited to rate_max per second; while a limit is active
    and the error would push further into it, the integral is held (conditional-integration
    anti-windup). Bumpless: the integral starts at zero and g_0 is the stationary opening.
    Integral and rate limit use the elapsed time dt between the measurements of consecutive
    steps (default: the period); a gap longer than `max_gap_s` counts as one period (the error
    over the gap is unknown, so it is not integrated)."""

    def __init__(self, k_p: float, k_i_per_s: float, g_min: float, g_max: float,
                 rate_max_per_s: float, period_s: float, g_0: float, max_gap_s: float = float("inf")):
        self.k_p, self.k_i = k_p, k_i_per_s
        self.g_min, self.g_max, self.rate_max = g_min, g_max, rate_max_per_s
        self.period_s, self.g_0, self.max_gap_s = period_s, g_0, max_gap_s
        self.integral = 0.0
        self.g_ref = g_0

    def track(self, g_applied: float, omega: float, omega_ref: float) -> None:
        """Bumpless transfer: while another controller (the MPC) is in control, follow the
        applied g*. The integral is set so that the PI law gives exactly g_applied at this
        error, g* = g_0 - (K_p e + K_i integral) = g_applied, and the rate limit starts from it;
        the next step() then moves from the applied g* as if this governor had been in control."""
        e = omega - omega_ref
        self.g_ref = min(self.g_max, max(self.g_min, g_applied))
        if self.k_i > 0:
            self.integral = (self.g_0 - self.g_ref - self.k_p * e) / self.k_i
        else:  # no integral action: the offset has nowhere to live but g_0
            self.g_0 = self.g_ref + self.k_p * e

    def step(self, omega: float, omega_ref: float, dt_s: float | None = None) -> PidOutput:
        """One step with measured speed `omega` and optimal speed omega*(P_g) `omega_ref`, `dt_s`
        after the previous step's measurement (default: the period)."""
        dt = self.period_s if dt_s is None or not 0 < dt_s <= self.max_gap_s else dt_s
        e = omega - omega_ref
        trial = self.integral + e * dt
        raw = self.g_0 - (self.k_p * e + self.k_i * trial)
        step_max = self.rate_max * dt
        lo = max(self.g_min, self.g_ref - step_max)
        hi = min(self.g_max, self.g_ref + step_max)
        g_ref = min(hi, max(lo, raw))
        # integrating moves raw by -K_i e T: hold it when that pushes further past the limit
        winding = (raw > hi and e < 0) or (raw < lo and e > 0)
        if not winding:
            self.integral = trial
        range_limited = (raw > hi and hi == self.g_max) or (raw < lo and lo == self.g_min)
        rate_limited = g_ref != raw and not range_limited
        self.g_ref = g_ref
        return PidOutput(g_ref=g_ref, error=e, omega_ref=omega_ref, range_limited=range_limited,
                         rate_limited=rate_limited, integrating=not winding)
