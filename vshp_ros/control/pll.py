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
    """Discrete type-2 PLL at a fixed period: phase error e_k = wrap(theta_k - theta_hat_k);
    integrator nu_(k+1) = nu_k + T k_i e_k (rad/s); oscillator rate w_k = k_p e_k + nu_(k+1);
    theta_hat_(k+1) = theta_hat_k + T w_k.

    Outputs at t_k: ROCOF = k_i e_k / (2 pi f_n) (the integrator's rate, exact on a frequency
    ramp in steady state) and delta_f = (w_k - T k_i e_k / 2) / (2 pi f_n) (w_k is the mean
    rate over [t_k, t_(k+1)); the half-step correction makes a ramp's steady-state error zero)."""

    def __init__(self, gains: PllGains, period_s: float, f_nominal_hz: float):
        self.gains, self.period_s = gains, period_s
        self.rad_s_per_pu = 2.0 * math.pi * f_nominal_hz
        self.theta_hat: float | None = None
        self.nu = 0.0

    def reset(self, theta: float, delta_f: float = 0.0) -> None:
        """Lock onto angle `theta` at frequency deviation `delta_f` (steady-state start)."""
        self.theta_hat = wrap_angle(theta)
        self.nu = delta_f * self.rad_s_per_pu

    def step(self, theta: float) -> PllOutput:
        """One period with measured angle `theta` (rad, any branch)."""
        if self.theta_hat is None:
            self.reset(theta)
        k_p, k_i, period = self.gains.k_p, self.gains.k_i, self.period_s
        e = wrap_angle(theta - self.theta_hat)
        self.nu += period * k_i * e
        rate = k_p * e + self.nu
        self.theta_hat = wrap_angle(self.theta_hat + period * rate)
        return PllOutput(
            delta_f=(rate - 0.5 * period * k_i * e) / self.rad_s_per_pu,
            rocof=k_i * e / self.rad_s_per_pu,
            phase_error=e,
        )
