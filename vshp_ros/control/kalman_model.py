"""The hydraulic model of the Kalman filter: eqs. (1)-(3) with x = [g, q, q_hr, h_st],
u = [g*, omega], y = [g, h_st, h, P_m]; its analytic Jacobians and their zero-order-hold
discretisation."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from ..models.servo import guide_vane_rate
from ..models.turbine import flow_rate, inlet_angle, mechanical_power
from ..models.waterway import headrace_flow_rate, surge_tank_rate, turbine_head
from ..settings.plant import PlantSettings

G, Q, Q_HR, H_ST = range(4)
G_REF, OMEGA = range(2)
STATES = ("g", "q", "q_hr", "h_st")
OUTPUTS = ("g", "h_st", "h", "p_m")


def rates(x: np.ndarray, u: np.ndarray, p: PlantSettings) -> np.ndarray:
    """dx/dt of eqs. (1)-(3): servo, turbine flow, headrace flow, surge tank."""
    g, q, q_hr, h_st = x
    h = turbine_head(h_st, q, q_hr, p.waterway)
    return np.array([
        guide_vane_rate(g, u[G_REF], p.servo.t_g_s),
        flow_rate(q, g, h, u[OMEGA], p),
        headrace_flow_rate(h_st, q, q_hr, p.waterway),
        surge_tank_rate(q, q_hr, p.waterway.c_s_s),
    ])


def outputs(x: np.ndarray, u: np.ndarray, p: PlantSettings) -> np.ndarray:
    """y = [g, h_st, h, P_m]: eq. (2) for h, eq. (3) for P_m."""
    g, q, q_hr, h_st = x
    return np.array([g, h_st, turbine_head(h_st, q, q_hr, p.waterway), mechanical_power(q, g, u[OMEGA], p)])


@dataclass(frozen=True)
class Linearisation:
    a: np.ndarray  # d(dx/dt)/dx, 4x4
    b: np.ndarray  # d(dx/dt)/du, 4x2
    c: np.ndarray  # dy/dx, 4x4
    d: np.ndarray  # dy/du, 4x2


def jacobians(x: np.ndarray, u: np.ndarray, p: PlantSettings) -> Linearisation:
    """Analytic Jacobians of eqs. (1)-(3) at (x, u), valid away from the stationary point too
    (the throttle term f_0 dq|dq| contributes 2 f_0 |dq|)."""
    g, q, q_hr, _ = x
    omega = u[OMEGA]
    ww, tb = p.waterway, p.turbine
    throttle = 2.0 * ww.f_0 * abs(q_hr - q)  # d(f_0 dq|dq|)/d(dq)
    dh = np.array([0.0, -throttle - 2.0 * ww.f_p1 * abs(q), throttle, 1.0])  # dh/dx
    k1 = 1.0 / (tb.t_w1_s * tb.q_r_over_q_rt)
    hr = p.h_r_over_h_rt
    a = np.zeros((4, 4))
    a[G, G] = -1.0 / p.servo.t_g_s
    a[Q] = k1 * hr * dh
    a[Q, G] += k1 * 2.0 * q * q / g**3
    a[Q, Q] += -k1 * 2.0 * q / g**2
    a[Q_HR, Q] = throttle / ww.t_w2_s
    a[Q_HR, Q_HR] = (-throttle - 2.0 * ww.f_p2 * abs(q_hr)) / ww.t_w2_s
    a[Q_HR, H_ST] = -1.0 / ww.t_w2_s
    a[H_ST, Q] = -1.0 / ww.c_s_s
    a[H_ST, Q_HR] = 1.0 / ww.c_s_s
    b = np.zeros((4, 2))
    b[G, G_REF] = 1.0 / p.servo.t_g_s
    b[Q, OMEGA] = -k1 * 2.0 * tb.sigma * omega

    # P_m = r q w (xi (q/g) T(g) - psi w), T = tan(a_R) sin(a_1) + cos(a_1), a_1 = asin(r g sin a_R)
    r, xi, psi = tb.q_r_over_q_rt, tb.xi, tb.psi
    a1 = inlet_angle(g, p)
    t_g = math.tan(tb.alpha_1r) * math.sin(a1) + math.cos(a1)
    da1_dg = r * math.sin(tb.alpha_1r) / math.cos(a1)
    dt_dg = (math.tan(tb.alpha_1r) * math.cos(a1) - math.sin(a1)) * da1_dg
    c = np.zeros((4, 4))
    c[0, G] = 1.0
    c[1, H_ST] = 1.0
    c[2] = dh
    c[3, G] = r * q * q * omega * xi * (dt_dg / g - t_g / g**2)
    c[3, Q] = r * omega * (2.0 * xi * (q / g) * t_g - psi * omega)
    d = np.zeros((4, 2))
    d[3, OMEGA] = r * q * (xi * (q / g) * t_g - 2.0 * psi * omega)
    return Linearisation(a=a, b=b, c=c, d=d)


def discretise_zoh(a: np.ndarray, b: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """x_(k+1) = F x_k + G u_k for dx/dt = A x + B u with u held over the period (exact ZOH,
    exp([[A, B], [0, 0]] T))."""
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = a, b
    phi = expm(block * period_s)
    return phi[:n, :n], phi[:n, n:]


def integrate(x: np.ndarray, u: np.ndarray, period_s: float, substeps: int, p: PlantSettings) -> np.ndarray:
    """The nonlinear eqs. (1)-(3) over one period with u held (classical RK4)."""
    h = period_s / substeps
    for _ in range(substeps):
        k1 = rates(x, u, p)
        k2 = rates(x + 0.5 * h * k1, u, p)
        k3 = rates(x + 0.5 * h * k2, u, p)
        k4 = rates(x + h * k3, u, p)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
