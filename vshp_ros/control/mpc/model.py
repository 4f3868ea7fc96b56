"""Continuous-time MPC model (paper Section III, DESIGN.md §7 sign convention Δf = f − f*).

x = [Δf, g, q, q_hr, h_st, ω], u = [P_g*, g*], d = P_pb (measured, held over the horizon).
The physics come from vshp_ros.models; this module adds the VSG/grid algebraic loop and the
analytic Jacobians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...models.generator import speed_rate
from ...models.servo import guide_vane_rate
from ...models.steady_state import hydraulic_steady_state
from ...models.turbine import flow_rate, inlet_angle, mechanical_power
from ...models.waterway import headrace_flow_rate, surge_tank_rate, turbine_head
from ...settings.plant import SharedSettings

DF, G, Q, Q_HR, H_ST, W = range(6)
P_REF, G_REF = range(2)
NX, NU = 6, 2
STATE_NAMES = ("delta_f", "g", "q", "q_hr", "h_st", "omega")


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

    NEWTON_ITERATIONS = 8
    NEWTON_TOL = 1e-13  # residual in P_m (pu)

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
        """ẋ = f(x, u, d): eqs. (1)-(6) (turbine without the paper's trailing 1/h)."""
        s = self.s
        df, g, q, q_hr, h_st, w = (float(v) for v in x)
        p_ref, g_ref = float(u[P_REF]), float(u[G_REF])
        h = turbine_head(h_st, q, q_hr, s.waterway)
        p_m = mechanical_power(q, g, w, s)
        p_g = self.p_g(df, p_ref, d)
        return np.array([
            self.rocof(df, p_ref, d),
            guide_vane_rate(g, g_ref, s.servo.t_g_s),
            flow_rate(q, g, h, w, s),
            headrace_flow_rate(h_st, q, q_hr, s.waterway),
            surge_tank_rate(q, q_hr, s.waterway.c_s_s),
            speed_rate(w, p_m, p_g, omega_ref, s.generator.h_s, s.generator.d),
        ])

    def jacobians(self, x: np.ndarray, u: np.ndarray, d: float, omega_ref: float) -> tuple[np.ndarray, np.ndarray]:
        """Analytic A = ∂f/∂x and B = ∂f/∂u of `rhs` (eq. (lin))."""
        s = self.s
        ww, tb = s.waterway, s.turbine
        df, g, q, q_hr, _, w = (float(v) for v in x)
        A = np.zeros((NX, NX))
        B = np.zeros((NX, NU))
        a_df, a_u, _, _ = self.grid_coefficients()
        c_df, c_u, _, _ = self.p_g_coefficients()
        A[DF, DF], B[DF, P_REF] = a_df, a_u
        A[G, G], B[G, G_REF] = -1.0 / s.servo.t_g_s, 1.0 / s.servo.t_g_s
        # eq. (2): heads and their slopes
        dq = q_hr - q
        dh_dq = -2.0 * ww.f_0 * abs(dq) - 2.0 * ww.f_p1 * abs(q)
        dh_dqhr = 2.0 * ww.f_0 * abs(dq)
        # eq. (3): turbine flow
        r = tb.q_r_over_q_rt
        kq = 1.0 / (tb.t_w1_s * r)
        hr = s.h_r_over_h_rt
        A[Q, G] = kq * 2.0 * q * q / g**3
        A[Q, Q] = kq * (hr * dh_dq - 2.0 * q / (g * g))
        A[Q, Q_HR] = kq * hr * dh_dqhr
        A[Q, H_ST] = kq * hr
        A[Q, W] = -kq * 2.0 * tb.sigma * w
        # eq. (2): headrace tunnel and surge tank
        A[Q_HR, Q] = 2.0 * ww.f_0 * abs(dq) / ww.t_w2_s
        A[Q_HR, Q_HR] = (-2.0 * ww.f_0 * abs(dq) - 2.0 * ww.f_p2 * abs(q_hr)) / ww.t_w2_s
        A[Q_HR, H_ST] = -1.0 / ww.t_w2_s
        A[H_ST, Q], A[H_ST, Q_HR] = -1.0 / ww.c_s_s, 1.0 / ww.c_s_s
        # eq. (3): mechanical power slopes
        a1 = inlet_angle(g, s)
        tan_r, sin_r = math.tan(tb.alpha_1r), math.sin(tb.alpha_1r)
        t_g = tan_r * math.sin(a1) + math.cos(a1)
        da1_dg = r * sin_r / math.cos(a1)
        dt_dg = (tan_r * math.cos(a1) - math.sin(a1)) * da1_dg
        ratio = q / g
        dpm_dq = r * w * (2.0 * tb.xi * ratio * t_g - tb.psi * w)
        dpm_dg = r * q * w * tb.xi * q * (dt_dg * g - t_g) / (g * g)
        dpm_dw = r * q * (tb.xi * ratio * t_g - 2.0 * tb.psi * w)
        # eq. (4): rotor
        gen = s.generator
        p_m = mechanical_power(q, g, w, s)
        p_g = self.p_g(df, float(u[P_REF]), d)
        inv = 1.0 / (2.0 * gen.h_s * w)
        num = p_m - p_g - gen.d * (w - omega_ref) * w
        A[W, DF] = -c_df * inv
        A[W, G] = dpm_dg * inv
        A[W, Q] = dpm_dq * inv
        A[W, W] = (dpm_dw - gen.d * (2.0 * w - omega_ref)) * inv - num * inv / w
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
        g, q, h_st = self.hydraulic_point(p_g, omega)
        x = np.array([df, g, q, q, h_st, omega])
        return OperatingPoint(x=x, u=np.array([p_g_ref_prev, g]), d=p_pb, p_g=p_g, clipped=clipped)

    def hydraulic_point(self, p_m: float, omega: float) -> tuple[float, float, float]:
        """(g, q, h_st) where eqs. (1)-(3) are stationary with output p_m at speed omega: Newton
        steps on q from the previous point (the relations of models.steady_state), falling back
        to `hydraulic_steady_state` when there is no previous point or Newton does not converge."""
        s, ww = self.s, self.s.waterway

        def point(q: float) -> tuple[float, float]:
            h_st = 1.0 - ww.f_p2 * q * q
            h = h_st - ww.f_p1 * q * q
            return q / math.sqrt(h * s.h_r_over_h_rt - s.turbine.sigma * (omega * omega - 1.0)), h_st

        q = self._q_prev
        for _ in range(self.NEWTON_ITERATIONS if q is not None else 0):
            eps = 1e-7
            r0 = mechanical_power(q, point(q)[0], omega, s) - p_m
            slope = (mechanical_power(q + eps, point(q + eps)[0], omega, s)
                     - mechanical_power(q - eps, point(q - eps)[0], omega, s)) / (2 * eps)
            if slope <= 0:  # past the power maximum: not the operating branch
                break
            q -= r0 / slope
            if abs(r0) < self.NEWTON_TOL:
                self._q_prev = q
                g, h_st = point(q)
                return g, q, h_st
        hp = hydraulic_steady_state(p_m, omega, s)
        self._q_prev = hp.q
        return hp.g, hp.q, hp.h_st
