"""Grid power balance estimator: the disturbance the MPC needs, from the PLL's frequency."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..models.timebase import STEP_TOL_S


class FirstOrderLowPass:
    """w/(s + w), discretised exactly for an input held over each step, using the input of
    the current step: y_k = a y_(k-1) + (1 - a) u_k, a = exp(-w dt_k), dt_k the elapsed time
    since the previous sample (default: the nominal period T)."""

    def __init__(self, omega_rad_s: float, period_s: float, initial: float = 0.0):
        self.omega, self.period_s = omega_rad_s, period_s
        self.a = math.exp(-omega_rad_s * period_s)
        self.y = initial

    def step(self, u: float, dt_s: float | None = None) -> float:
        a = self.a if dt_s is None or abs(dt_s - self.period_s) <= STEP_TOL_S else math.exp(-self.omega * dt_s)
        self.y = a * self.y + (1.0 - a) * u
        return self.y


@dataclass(frozen=True)
class PowerBalanceOutput:
    p_pb: float  # power balance of the grid without the VSHP, VSHP base
    delta_f_filtered: float
    rocof_filtered: float
    h_grid: float  # grid inertia used, s on the VSHP base


class PowerBalanceEstimator:
    """Eq. (7) with delta_f = f - f* (docs/architecture.md §7), on the VSHP base (no omega_s in per unit):
    P_pb = -P_g + 2 H_g,v LPF_w_fdot(d(delta_f)/dt) + D_m LPF_w_f(delta_f).
    The filters start at zero, so at t = 0 (grid at rest) P_pb = -P_g."""

    def __init__(self, h_grid_v: float, d_m: float, omega_f_rad_s: float,
                 omega_fdot_rad_s: float, period_s: float):
        self.h_grid, self.d_m = h_grid_v, d_m
        self.lpf_f = FirstOrderLowPass(omega_f_rad_s, period_s)
        self.lpf_fdot = FirstOrderLowPass(omega_fdot_rad_s, period_s)

    def set_h_grid(self, h_grid_v: float) -> None:
        """New grid inertia (VSHP base) as the TSO reports it after an event."""
        self.h_grid = h_grid_v

    def step(self, p_g: float, delta_f: float, rocof: float, dt_s: float | None = None) -> PowerBalanceOutput:
        """One sample, `dt_s` after the previous one (default: the nominal period)."""
        df = self.lpf_f.step(delta_f, dt_s)
        dfdot = self.lpf_fdot.step(rocof, dt_s)
        p_pb = -p_g + 2.0 * self.h_grid * dfdot + self.d_m * df
        return PowerBalanceOutput(p_pb=p_pb, delta_f_filtered=df, rocof_filtered=dfdot, h_grid=self.h_grid)
