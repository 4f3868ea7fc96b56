"""Stationary operating points of the hydraulic system."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from scipy.optimize import brentq

from ..settings.plant import PlantSettings
from .turbine import mechanical_power


@dataclass(frozen=True)
class HydraulicPoint:
    g: float
    q: float
    q_hr: float
    h_st: float
    h: float
    omega: float
    p_m: float


def hydraulic_steady_state(p_m: float, omega: float, p: PlantSettings) -> HydraulicPoint:
    """The point where eqs. (1)-(3) are stationary (g* = g, q = q_hr) and the turbine gives
    P_m at speed omega: h_st = 1 - f_p2 q^2, h = h_st - f_p1 q^2, and dq/dt = 0 gives
    q/g = sqrt(h H_R/H_Rt - sigma (omega^2 - 1)); P_m(q) = p_m is solved for q."""
    ww = p.waterway

    def point(q: float) -> tuple[float, float, float]:
        h_st = 1.0 - ww.f_p2 * q * q
        h = h_st - ww.f_p1 * q * q
        ratio_sq = h * p.h_r_over_h_rt - p.turbine.sigma * (omega * omega - 1.0)
        g = q / math.sqrt(ratio_sq)
        return g, h_st, h

    def residual(q: float) -> float:
        g, _, _ = point(q)
        return mechanical_power(q, g, omega, p) - p_m

    # P_m(q) rises to a maximum and falls as friction eats the head: take the rising branch.
    q_max = math.sqrt(0.9 / (ww.f_p1 + ww.f_p2))
    grid = [q_max * (i + 1) / 400 for i in range(400)]
    lo = next((a for a, b in itertools.pairwise(grid) if residual(a) <= 0 < residual(b)), None)
    if lo is None:
        raise ValueError(f"no stationary hydraulic point for P_m = {p_m:.4g} at omega = {omega:.4g}")
    q = brentq(residual, lo, lo + q_max / 400, xtol=1e-15, rtol=1e-15)
    g, h_st, h = point(q)
    return HydraulicPoint(g=g, q=q, q_hr=q, h_st=h_st, h=h, omega=omega, p_m=p_m)
