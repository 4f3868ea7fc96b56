"""Stationary operating points of the hydraulic system (one home for the plant's initial state,
the KF's linearisation point, the PI governor's bumpless start and the MPC's linearisation)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from ..settings.base import SettingsError
from ..settings.plant import PlantSettings, SharedSettings
from . import hydraulics as hyd
from .hydraulics import power_slopes
from .optimal_speed import optimal_speed
from .turbine import mechanical_power

#: the bracketing search for q covers the flows at which friction, (f_p1 + f_p2) q^2, leaves at
#: least this share of the reservoir head: P_m(q) has passed its maximum well before
SEARCH_HEAD_LEFT = 0.1
#: grid points of that search (the root is then polished by brentq to machine precision)
SEARCH_POINTS = 400
#: Newton on q from a previous point (the MPC's every step): iterations, and the residual in P_m
#: (pu) at which it stops; otherwise the bracketing search decides
NEWTON_ITERATIONS = 8
NEWTON_TOL = 1e-13
#: brentq's absolute and relative tolerance on q: machine precision
BRENTQ_TOL = 1e-15


@dataclass(frozen=True)
class HydraulicPoint:
    g: float
    q: float
    q_hr: float
    h_st: float
    h: float
    omega: float
    p_m: float

    def state(self) -> np.ndarray:
        """The hydraulic state in the layout of models.hydraulics (models/layout.py HYDRAULIC_STATES)."""
        return np.array([getattr(self, name) for name in hyd.STATES], dtype=float)


def _relations(q: float, omega: float, p: PlantSettings) -> tuple[float, float, float, float]:
    """(g, h_st, h, dg/dq) on the stationary manifold at flow q >= 0: h_st = 1 - f_p2 q^2,
    h = h_st - f_p1 q^2, and dq/dt = 0 of eq. (3) gives q/g = sqrt(h H_R/H_Rt - sigma (omega^2 - 1))."""
    ww = p.waterway
    h_st = 1.0 - ww.f_p2 * q * q
    h = h_st - ww.f_p1 * q * q
    ratio_sq = h * p.h_r_over_h_rt - p.turbine.sigma * (omega * omega - 1.0)
    root = math.sqrt(ratio_sq)
    g = q / root
    # d(ratio_sq)/dq = -2 (f_p1 + f_p2) q H_R/H_Rt
    dg_dq = (ratio_sq + (ww.f_p1 + ww.f_p2) * q * q * p.h_r_over_h_rt) / (ratio_sq * root)
    return g, h_st, h, dg_dq


def _point(q: float, omega: float, p_m: float, p: PlantSettings) -> HydraulicPoint:
    g, h_st, h, _ = _relations(q, omega, p)
    return HydraulicPoint(g=g, q=q, q_hr=q, h_st=h_st, h=h, omega=omega, p_m=p_m)


def _newton(p_m: float, omega: float, p: PlantSettings, q: float) -> float | None:
    """Newton steps on P_m(q) = p_m along the stationary manifold from q; None when it does not
    converge or leaves the rising branch."""
    for _ in range(NEWTON_ITERATIONS):
        g, _, _, dg_dq = _relations(q, omega, p)
        r0 = mechanical_power(q, g, omega, p) - p_m
        dpm_dq, dpm_dg, _ = power_slopes(q, g, omega, p)
        slope = dpm_dq + dpm_dg * dg_dq
        if slope <= 0:  # past the power maximum: not the operating branch
            return None
        q -= r0 / slope
        if abs(r0) < NEWTON_TOL:
            return q
    return None


def hydraulic_steady_state(p_m: float, omega: float, p: PlantSettings,
                           q_start: float | None = None) -> HydraulicPoint:
    """The point where eqs. (1)-(3) are stationary (g* = g, q = q_hr) and the turbine gives P_m
    at speed omega: h_st = 1 - f_p2 q^2, h = h_st - f_p1 q^2, and dq/dt = 0 gives
    q/g = sqrt(h H_R/H_Rt - sigma (omega^2 - 1)); P_m(q) = p_m is solved for q.

    Parameters
    ----------
    p_m : float
        Mechanical power (pu).
    omega : float
        Turbine speed (pu).
    p : PlantSettings
    q_start : float, optional
        A nearby stationary flow (the previous point): Newton steps from it, with the analytic
        slope of eq. (3) along the stationary relations, before the bracketing search.

    Returns
    -------
    HydraulicPoint

    Raises
    ------
    ValueError
        No stationary point on the rising branch of P_m(q).

    Notes
    -----
    The bracketing search takes the first sign change of P_m(q) - p_m on SEARCH_POINTS points
    (P_m rises to a maximum and falls as friction eats the head: the rising branch is the
    operating one) and polishes it with `scipy.optimize.brentq`.
    """
    if q_start is not None:
        q = _newton(p_m, omega, p, q_start)
        if q is not None:
            return _point(q, omega, p_m, p)
    ww = p.waterway

    def residual(q: float) -> float:
        g, _, _, _ = _relations(q, omega, p)
        return mechanical_power(q, g, omega, p) - p_m

    q_max = math.sqrt((1.0 - SEARCH_HEAD_LEFT) / (ww.f_p1 + ww.f_p2))
    step = q_max / SEARCH_POINTS
    grid = [q_max * (i + 1) / SEARCH_POINTS for i in range(SEARCH_POINTS)]
    lo = next((a for a, b in itertools.pairwise(grid) if residual(a) <= 0 < residual(b)), None)
    if lo is None:
        raise ValueError(f"no stationary hydraulic point for P_m = {p_m:.4g} at omega = {omega:.4g}")
    q = brentq(residual, lo, lo + step, xtol=BRENTQ_TOL, rtol=BRENTQ_TOL)
    return _point(q, omega, p_m, p)


def check_operating_point(shared: SharedSettings) -> None:
    """The run starts at P_g0 and omega*(P_g0), eq. (8): that point must be stationary
    (eqs. (1)-(3)) with a guide vane opening inside the servo's end stops. SettingsError
    naming the key (relative to the shared section)."""
    p = shared.plant
    omega = optimal_speed(p.rating.p_g0, p.optimal_speed)
    if not 0.7 <= omega <= 1.3:
        raise SettingsError("plant.optimal_speed", f"omega*(P_g0 = {p.rating.p_g0}) = {omega:.4g}: outside "
                            "a variable speed unit's span 0.7-1.3 pu (knots and slopes of eq. (8))")
    try:
        g = hydraulic_steady_state(p.rating.p_g0, omega, p).g
    except ValueError:
        raise SettingsError("plant.optimal_speed", f"no stationary hydraulic point at P_g0 = {p.rating.p_g0} "
                            f"and omega*(P_g0) = {omega:.4g}: the turbine cannot give that power at that "
                            "speed (eq. (3), eq. (8))") from None
    if not p.servo.g_ref_min <= g <= p.servo.g_ref_max:
        raise SettingsError("plant.optimal_speed", f"the initial point P_g0 = {p.rating.p_g0} at omega* = "
                            f"{omega:.4g} needs g = {g:.4g}, outside the servo's end stops "
                            f"[{p.servo.g_ref_min}, {p.servo.g_ref_max}]")
