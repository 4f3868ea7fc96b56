"""Continuous-time MPC model (paper Section III, docs/architecture.md §7 sign convention Δf = f − f*).

x = [Δf, g, q, q_hr, h_st, ω], u = [P_g*, g*], d = P_pb (measured, held over the horizon).
The hydraulics (rates, Jacobians, stationary point) are the shared models.hydraulics and
models.steady_state; this module adds the VSG/grid algebraic loop and the rotor row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...models import hydraulics as hyd
from ...models.generator import speed_rate
from ...models.steady_state import HydraulicPoint, hydraulic_steady_state
from ...settings.plant import SharedSettings

# x = [delta_f, the hydraulic block of models.hydraulics, omega]
DF = 0
HYD = slice(1, 1 + hyd.N_STATES)
G, Q, Q_HR, H_ST = (1 + i for i in (hyd.G, hyd.Q, hyd.Q_HR, hyd.H_ST))
W = 1 + hyd.N_STATES
NX = W + 1
P_REF, G_REF = range(2)
NU = 2


@dataclass(frozen=True)
class OperatingPoint:
    """Linearisation point (x_s, u_s) for disturbance d; `clipped` when no stationary point
    exists (then f(x_s, u_s, d) != 0 and is kept as an affine term)."""

    x: np.ndarray
    u: np.ndarray
    d: float
    p_g: float
    clipped: bool


class MpcModel:
    """Eqs. (1)-(6) with the VSG (5). The controller sets `h_grid` (H_g,v on the VSHP base) and
    `p_g_saturated` every step: None while the VSG works in its range, else the converter limit
    it is clipped to (the converter clip linearised at the current point: P_g is then that
    constant and the VSG no longer acts on Δf)."""

    def __init__(self, shared: SharedSettings, p_g_min: float, p_g_max: float):
        self.s = shared.plant
        self.k_p, self.k_d = shared.vsg.k_p, shared.vsg.k_d_s
        self.d_m = shared.tso.d_m
        self.h_grid = shared.h_grid_v
        self.p_g_min, self.p_g_max = p_g_min, p_g_max
        self.p_g_saturated: float | None = None
        self._q_prev: float | None = None

    # -- grid and VSG: linear, exact -----------------------------------------------------------
    def grid_coefficients(self) -> tuple[float, float, float, float]:
        """Eq. (6), 2H_g dΔf/dt = P_g + P_pb − D_m Δf, with the VSG (5) and its k_d loop solved:
        dΔf/dt = (P_g* + P_pb − (k_p + D_m)Δf)/(2H_g + k_d); saturated: (P_lim + P_pb − D_m Δf)/(2H_g).
        Returns the coefficients (on Δf, P_g*, P_pb, 1)."""
        if self.p_g_saturated is not None:
            k = 2.0 * self.h_grid
            return -self.d_m / k, 0.0, 1.0 / k, self.p_g_saturated / k
        k = 2.0 * self.h_grid + self.k_d
        return -(self.k_p + self.d_m) / k, 1.0 / k, 1.0 / k, 0.0

    def p_g_coefficients(self) -> tuple[float, float, float, float]:
        """Eq. (5): P_g = P_g* − k_p Δf − k_d dΔf/dt (or the converter limit when saturated), as
        coefficients on (Δf, P_g*, P_pb, 1)."""
        if self.p_g_saturated is not None:
            return 0.0, 0.0, 0.0, self.p_g_saturated
        a_df, a_u, a_d, _ = self.grid_coefficients()
        return -self.k_p - self.k_d * a_df, 1.0 - self.k_d * a_u, -self.k_d * a_d, 0.0

    def vsg_command(self, delta_f: float, rocof: float, p_g_ref: float) -> float:
        """Eq. (5) unclipped: what the VSG asks of the converter."""
        return p_g_ref - self.k_p * delta_f - self.k_d * rocof

    def rocof(self, delta_f: float, p_g_ref: float, p_pb: float) -> float:
        a_df, a_u, a_d, a_0 = self.grid_coefficients()
        return a_df * delta_f + a_u * p_g_ref + a_d * p_pb + a_0

    def p_g(self, delta_f: float, p_g_ref: float, p_pb: float) -> float:
        c_df, c_u, c_d, c_0 = self.p_g_coefficients()
        return c_df * delta_f + c_u * p_g_ref + c_d * p_pb + c_0

    # -- full right-hand side ------------------------------------------------------------------
    def rhs(self, x: np.ndarray, u: np.ndarray, d: float, omega_ref: float) -> np.ndarray:
        """ẋ = f(x, u, d): eqs. (1)-(6) (turbine without the paper's trailing 1/h); the hydraulic
        rows are models.hydraulics.rates."""
        s = self.s
        df, w = float(x[DF]), float(x[W])
        p_ref, g_ref = float(u[P_REF]), float(u[G_REF])
        xh = x[HYD]
        p_m = hyd.power(xh, w, s)
        p_g = self.p_g(df, p_ref, d)
        out = np.empty(NX)
        out[DF] = self.rocof(df, p_ref, d)
        out[HYD] = hyd.derivatives(*(float(v) for v in xh), g_ref, w, s)
        out[W] = speed_rate(w, p_m, p_g, omega_ref, s.generator.h_s, s.generator.d)
        return out

    def jacobians(self, x: np.ndarray, u: np.ndarray, d: float, omega_ref: float) -> tuple[np.ndarray, np.ndarray]:
        """Analytic A = ∂f/∂x and B = ∂f/∂u of `rhs` (eq. (lin)): the hydraulic block from
        models.hydraulics.jacobians, the grid row of the solved VSG loop, the rotor row of eq. (4)."""
        s = self.s
        df, w = float(x[DF]), float(x[W])
        xh = x[HYD]
        jac = hyd.jacobians(xh, (float(u[G_REF]), w), s)
        A = np.zeros((NX, NX))
        B = np.zeros((NX, NU))
        a_df, a_u, _, _ = self.grid_coefficients()
        c_df, c_u, _, _ = self.p_g_coefficients()
        A[DF, DF], B[DF, P_REF] = a_df, a_u
        A[HYD, HYD] = jac.a
        A[HYD, W] = jac.b[:, hyd.OMEGA]
        B[HYD, G_REF] = jac.b[:, hyd.G_REF]
        # eq. (4): rotor
        gen = s.generator
        p_m = hyd.power(xh, w, s)
        p_g = self.p_g(df, float(u[P_REF]), d)
        inv = 1.0 / (2.0 * gen.h_s * w)
        num = p_m - p_g - gen.d * (w - omega_ref) * w
        A[W, DF] = -c_df * inv
        A[W, HYD] = jac.dpm_dx * inv
        A[W, W] = (jac.dpm_domega - gen.d * (2.0 * w - omega_ref)) * inv - num * inv / w
        B[W, P_REF] = -c_u * inv
        return A, B

    # -- linearisation point -------------------------------------------------------------------
    def operating_point(self, p_pb: float, p_g_ref_prev: float, omega: float, delta_f: float) -> OperatingPoint:
        """Stationary point from P_pb and the previous P_g* with g* = g and ω = `omega` (the
        reference ω*): Δf_s = (P_g* + P_pb)/(k_p + D_m), P_g,s = P_g* − k_p Δf_s. When P_g,s is
        outside [p_g_min, p_g_max] (or the VSG is saturated) there is none: P_g,s is clipped
        (the saturation limit), Δf_s chosen so that eq. (5) gives P_g,s (saturated: the measured
        `delta_f`), and the grid row keeps a non-zero f(x_s, u_s)."""
        if self.p_g_saturated is not None:
            df, p_g, clipped = delta_f, min(self.p_g_max, max(self.p_g_min, self.p_g_saturated)), True
        else:
            df = (p_g_ref_prev + p_pb) / (self.k_p + self.d_m)
            p_g = p_g_ref_prev - self.k_p * df
            clipped = not self.p_g_min <= p_g <= self.p_g_max
            if clipped:
                p_g = min(self.p_g_max, max(self.p_g_min, p_g))
                c_df, c_u, c_d, _ = self.p_g_coefficients()
                df = (p_g - c_u * p_g_ref_prev - c_d * p_pb) / c_df
        hp = self.hydraulic_point(p_g, omega)
        x = np.empty(NX)
        x[DF], x[HYD], x[W] = df, hp.state(), omega
        return OperatingPoint(x=x, u=np.array([p_g_ref_prev, hp.g]), d=p_pb, p_g=p_g, clipped=clipped)

    def hydraulic_point(self, p_m: float, omega: float) -> HydraulicPoint:
        """The point where eqs. (1)-(3) are stationary with output p_m at speed omega
        (models.steady_state, Newton from the previous step's flow)."""
        hp = hydraulic_steady_state(p_m, omega, self.s, q_start=self._q_prev)
        self._q_prev = hp.q
        return hp
