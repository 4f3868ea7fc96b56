"""Type-2 phase-locked loop on the voltage phasor angle: grid frequency deviation and ROCOF.

The angle is measured against a frame rotating at nominal frequency, so its rate is
d(theta)/dt = 2 pi f_nominal delta_f (delta_f = f - f*, per unit). The loop is a phase
detector (wrapped angle error), a PI loop filter and an integrator (the oscillator phase):
two integrators in the loop, so a frequency step is tracked with zero steady-state phase
error and a frequency ramp with a constant phase error.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

from ..models.timebase import STEP_TOL_S


def wrap_angle(theta: float) -> float:
    """theta wrapped to (-pi, pi]."""
    w = math.remainder(theta, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


@dataclass(frozen=True)
class PllGains:
    k_p: float  # proportional gain of the loop filter, 1/s
    k_i: float  # integral gain of the loop filter, 1/s^2


def pll_gains(bandwidth_rad_s: float, damping: float, period_s: float) -> PllGains:
    """Gains of the discrete loop whose closed-loop poles are the continuous type-2 poles
    s^2 + 2 zeta w_n s + w_n^2 = 0 mapped by z = exp(s T) (pole matching).

    With the update of `TypeTwoPll.step`, the loop's characteristic polynomial is
    z^2 + (T k_p + T^2 k_i - 2) z + (1 - T k_p), so T k_p = 1 - z1 z2 and
    T^2 k_i = (1 - z1)(1 - z2)."""
    root = cmath.sqrt(damping**2 - 1.0)
    z1 = cmath.exp((-damping + root) * bandwidth_rad_s * period_s)
    z2 = cmath.exp((-damping - root) * bandwidth_rad_s * period_s)
    k_p = (1.0 - (z1 * z2).real) / period_s
    k_i = ((1.0 - z1) * (1.0 - z2)).real / period_s**2
    return PllGains(k_p=k_p, k_i=k_i)


@dataclass(frozen=True)
class PllOutput:
    delta_f: float  # f - f*, per unit of f_nominal
    rocof: float  # d(delta_f)/dt, per unit per second
    phase_error: float  # wrapped angle error, rad


class TypeTwoPll:
    """Discrete type-2 PLL at its period T: phase error e_k = wrap(theta_k - theta_hat_k);
    integrator nu_(k+1) = nu_k + T k_i e_k (rad/s); oscillator rate w_k = k_p e_k + nu_(k+1);
    theta_hat_(k+1) = theta_hat_k + T w_k.

    Outputs at t_k: ROCOF = k_i e_k / (2 pi f_n) (the integrator's rate, exact on a frequency
    ramp in steady state) and delta_f = (w_k - T k_i e_k / 2) / (2 pi f_n) (w_k is the mean
    rate over [t_k, t_(k+1)); the half-step correction makes a ramp's steady-state error zero).

    Each sample comes with the elapsed time dt since the previous one (the difference of their
    stamps, not an assumed period). The loop advances over dt in n = round(dt/T) steps of dt/n
    (gains of `pll_gains` at that step), the angle interpolated linearly between the two
    samples. A missing sample therefore adds a step on the interpolated angle instead of
    doubling one phase error (which, through the VSG's k_d, was a P_g spike of about 0.2 pu at
    delta_f = 0.4 %). A gap longer than `max_gap_s` (the angle may have turned by more than pi)
    relocks: theta_hat jumps to the measured angle (advanced one period at the held frequency),
    the frequency integrator is kept, the ROCOF restarts from zero."""

    def __init__(self, gains: PllGains, period_s: float, f_nominal_hz: float,
                 bandwidth_rad_s: float | None = None, damping: float | None = None,
                 max_gap_s: float = math.inf):
        self.gains, self.period_s = gains, period_s
        self.rad_s_per_pu = 2.0 * math.pi * f_nominal_hz
        self.design = (bandwidth_rad_s, damping) if bandwidth_rad_s is not None and damping is not None else None
        self.max_gap_s = max_gap_s
        self.theta_hat: float | None = None
        self.theta_meas = 0.0  # the angle of the previous sample
        self.nu = 0.0
        self.relocks = 0
        self._gains: dict[int, PllGains] = {}

    @classmethod
    def designed(cls, bandwidth_rad_s: float, damping: float, period_s: float, f_nominal_hz: float,
                 max_gap_s: float = math.inf) -> TypeTwoPll:
        """The loop with poles at s^2 + 2 zeta w_n s + w_n^2 = 0 for any step length."""
        return cls(pll_gains(bandwidth_rad_s, damping, period_s), period_s, f_nominal_hz,
                   bandwidth_rad_s, damping, max_gap_s)

    def gains_at(self, dt_s: float) -> PllGains:
        """Gains for a step of dt_s (pole matching at dt_s; cached per microsecond)."""
        if self.design is None or abs(dt_s - self.period_s) <= STEP_TOL_S:
            return self.gains
        key = round(dt_s * 1e6)
        g = self._gains.get(key)
        if g is None:
            g = self._gains[key] = pll_gains(self.design[0], self.design[1], key * 1e-6)
        return g

    def reset(self, theta: float, delta_f: float = 0.0) -> None:
        """Lock onto angle `theta` at frequency deviation `delta_f` (steady-state start)."""
        self.theta_hat = wrap_angle(theta)
        self.theta_meas = self.theta_hat
        self.nu = delta_f * self.rad_s_per_pu

    def step(self, theta: float, dt_s: float | None = None) -> PllOutput:
        """One sample: measured angle `theta` (rad, any branch), `dt_s` after the previous sample
        (default: the period)."""
        if self.theta_hat is None:
            self.reset(theta)
        dt = self.period_s if dt_s is None else dt_s
        if not dt > 0:
            raise ValueError(f"PLL step needs a positive elapsed time, got {dt}")
        if dt > self.max_gap_s:  # too long without a sample to trust the unwrapped angle
            self.relocks += 1
            self.theta_meas = wrap_angle(theta)
            self.theta_hat = wrap_angle(theta + self.period_s * self.nu)  # the next sample's, at nu
            return PllOutput(delta_f=self.nu / self.rad_s_per_pu, rocof=0.0, phase_error=0.0)
        n = max(1, round(dt / self.period_s))
        if n == 1:
            out = self._advance(theta, dt)
        else:
            start, turn = self.theta_meas, wrap_angle(theta - self.theta_meas)
            for j in range(1, n + 1):
                out = self._advance(start + turn * j / n, dt / n)
        self.theta_meas = wrap_angle(theta)
        return out

    def _advance(self, theta: float, h: float) -> PllOutput:
        g = self.gains_at(h)
        e = wrap_angle(theta - self.theta_hat)
        self.nu += h * g.k_i * e
        rate = g.k_p * e + self.nu
        self.theta_hat = wrap_angle(self.theta_hat + h * rate)
        return PllOutput(
            delta_f=(rate - 0.5 * h * g.k_i * e) / self.rad_s_per_pu,
            rocof=g.k_i * e / self.rad_s_per_pu,
            phase_error=e,
        )
