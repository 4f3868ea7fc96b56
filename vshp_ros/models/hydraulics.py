"""The hydraulic system of eqs. (1)-(3), written once for the plant, the Kalman filter and the MPC.

State x = [g, q, q_hr, h_st] (guide vane opening, turbine flow, headrace flow, surge tank head),
input u = [g*, omega] (guide vane reference, turbine speed), algebraic outputs the turbine head h
(eq. (2)) and the mechanical power P_m (eq. (3)). The plant (models.plant), the KF
(control.kalman_model) and the MPC (control.mpc.model) put this block first in their own state
(the MPC after delta_f) and read its indices from here, so a new hydraulic state is added in this
module, its stationary value in models.steady_state, and the layouts follow.

The component equations are the small functions of models.servo, models.waterway and
models.turbine; this module composes them and adds their analytic Jacobians and one RK4 step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..settings.plant import PlantSettings
from .layout import HYDRAULIC_STATES
from .servo import guide_vane_rate
from .turbine import flow_rate, inlet_angle, mechanical_power
from .waterway import headrace_flow_rate, surge_tank_rate, turbine_head

STATES = HYDRAULIC_STATES  # ("g", "q", "q_hr", "h_st"), declared in models/layout.py
G, Q, Q_HR, H_ST = range(len(STATES))
N_STATES = len(STATES)
INPUTS = ("g_ref", "omega")
G_REF, OMEGA = range(len(INPUTS))


def derivatives(g: float, q: float, q_hr: float, h_st: float, g_ref: float, omega: float,
                p: PlantSettings, h: float | None = None) -> tuple[float, float, float, float]:
    """Eqs. (1)-(3) on scalars: (dg/dt, dq/dt, dq_hr/dt, dh_st/dt) (the plant's inner loop).

    Parameters
    ----------
    g, q, q_hr, h_st : float
        The hydraulic state (pu).
    g_ref, omega : float
        Guide vane reference g* and turbine speed omega (pu).
    p : PlantSettings
        Servo, waterway and turbine parameters.
    h : float, optional
        The turbine head of eq. (2) at this state, when the caller has computed it already.

    Returns
    -------
    tuple of float
        The four time derivatives (pu/s).
    """
    if h is None:
        h = turbine_head(h_st, q, q_hr, p.waterway)
    return (guide_vane_rate(g, g_ref, p.servo.t_g_s),
            flow_rate(q, g, h, omega, p),
            headrace_flow_rate(h_st, q, q_hr, p.waterway),
            surge_tank_rate(q, q_hr, p.waterway.c_s_s))


def rates(x: Sequence[float], u: Sequence[float], p: PlantSettings) -> np.ndarray:
    """dx/dt = f(x, u) of eqs. (1)-(3): servo, turbine flow, headrace flow, surge tank.

    Parameters
    ----------
    x : sequence of float, length N_STATES
        [g, q, q_hr, h_st] (pu).
    u : sequence of float, length 2
        [g*, omega] (pu).
    p : PlantSettings

    Returns
    -------
    numpy.ndarray, shape (N_STATES,)
        dx/dt (pu/s).
    """
    return np.array(derivatives(x[G], x[Q], x[Q_HR], x[H_ST], u[G_REF], u[OMEGA], p))


def head(x: Sequence[float], p: PlantSettings) -> float:
    """Eq. (2): the head over the turbine h = h_st + f_0 dq|dq| - f_p1 q|q| at state x (pu)."""
    return turbine_head(x[H_ST], x[Q], x[Q_HR], p.waterway)


def power(x: Sequence[float], omega: float, p: PlantSettings) -> float:
    """Eq. (3) (without the paper's trailing 1/h): the mechanical power P_m at state x and speed
    omega (pu)."""
    return mechanical_power(x[Q], x[G], omega, p)


def power_slopes(q: float, g: float, omega: float, p: PlantSettings) -> tuple[float, float, float]:
    """Partial derivatives (dP_m/dq, dP_m/dg, dP_m/domega) of eq. (3),
    P_m = r q omega (xi (q/g) T(g) - psi omega), T = tan(a_R) sin(a_1) + cos(a_1),
    a_1 = asin(r g sin a_R), r = Q_R/Q_Rt."""
    tb = p.turbine
    r, xi, psi = tb.q_r_over_q_rt, tb.xi, tb.psi
    a1 = inlet_angle(g, p)
    tan_r, sin_r = math.tan(tb.alpha_1r), math.sin(tb.alpha_1r)
    t_g = tan_r * math.sin(a1) + math.cos(a1)
    da1_dg = r * sin_r / math.cos(a1)
    dt_dg = (tan_r * math.cos(a1) - math.sin(a1)) * da1_dg
    ratio = q / g
    dpm_dq = r * omega * (2.0 * xi * ratio * t_g - psi * omega)
    dpm_dg = r * q * omega * xi * q * (dt_dg * g - t_g) / (g * g)
    dpm_domega = r * q * (xi * ratio * t_g - 2.0 * psi * omega)
    return dpm_dq, dpm_dg, dpm_domega


@dataclass(frozen=True)
class Jacobians:
    """Analytic first derivatives of eqs. (1)-(3) at one point (x, u)."""

    a: np.ndarray  # d(dx/dt)/dx, N_STATES x N_STATES
    b: np.ndarray  # d(dx/dt)/du, N_STATES x 2, u = [g*, omega]
    dh_dx: np.ndarray  # dh/dx of eq. (2), N_STATES
    dpm_dx: np.ndarray  # dP_m/dx of eq. (3), N_STATES
    dpm_domega: float  # dP_m/domega of eq. (3)


def jacobians(x: Sequence[float], u: Sequence[float], p: PlantSettings) -> Jacobians:
    """Analytic Jacobians of eqs. (1)-(3) and of the outputs h and P_m at (x, u) (eq. (lin)):
    `state_jacobians` and `output_jacobians` together.

    Valid away from the stationary point too: the throttle term f_0 dq|dq| contributes
    2 f_0 |dq|. Checked against central finite differences of `rates`, `head` and `power` in
    test/test_hydraulics.py.

    Parameters
    ----------
    x : sequence of float, length N_STATES
        [g, q, q_hr, h_st] (pu); g > 0.
    u : sequence of float, length 2
        [g*, omega] (pu).
    p : PlantSettings

    Returns
    -------
    Jacobians
    """
    a, b = state_jacobians(x, u, p)
    dh_dx, dpm_dx, dpm_domega = output_jacobians(x, u, p)
    return Jacobians(a=a, b=b, dh_dx=dh_dx, dpm_dx=dpm_dx, dpm_domega=dpm_domega)


def state_jacobians(x: Sequence[float], u: Sequence[float], p: PlantSettings) -> tuple[np.ndarray, np.ndarray]:
    """A = d(dx/dt)/dx (N_STATES x N_STATES) and B = d(dx/dt)/du (N_STATES x 2) of eqs. (1)-(3)
    at (x, u) (eq. (lin)): what a prediction needs, `jacobians` without the outputs."""
    g, q, q_hr = float(x[G]), float(x[Q]), float(x[Q_HR])
    omega = float(u[OMEGA])
    c = _constants(p)
    throttle = c.two_f_0 * abs(q_hr - q)  # d(f_0 dq|dq|)/d(dq)
    dh_q = -throttle - c.two_f_p1 * abs(q)
    khr = c.kq * c.hr  # the row dq/dt = kq (hr h - ...) is kq hr dh/dx, plus the q/g terms
    a = np.array([
        [c.minus_inv_t_g, 0.0, 0.0, 0.0],
        [khr * 0.0 + c.kq * 2.0 * q * q / g**3, khr * dh_q - c.kq * 2.0 * q / g**2, khr * throttle, khr * 1.0],
        [0.0, throttle / c.t_w2, (-throttle - c.two_f_p2 * abs(q_hr)) / c.t_w2, c.minus_inv_t_w2],
        [0.0, c.minus_inv_c_s, c.inv_c_s, 0.0]])
    b = np.array([[c.inv_t_g, 0.0], [0.0, -c.kq * 2.0 * c.sigma * omega], [0.0, 0.0], [0.0, 0.0]])
    return a, b


def output_jacobians(x: Sequence[float], u: Sequence[float], p: PlantSettings) -> tuple[np.ndarray, np.ndarray, float]:
    """(dh/dx of eq. (2), dP_m/dx of eq. (3), dP_m/domega of eq. (3)) at (x, u): what a
    measurement update needs, `jacobians` without A and B (from `outputs_and_slopes`)."""
    return outputs_and_slopes(x, u[OMEGA], p)[2:]


def outputs_and_slopes(x: Sequence[float], omega: float,
                       p: PlantSettings) -> tuple[float, float, np.ndarray, np.ndarray, float]:
    """(h, P_m, dh/dx, dP_m/dx, dP_m/domega) at state x and speed omega: `head`, `power` and
    `output_jacobians` in one pass, what the Kalman filter's update needs each step.

    The same operations as those functions (models.waterway, models.turbine, `power_slopes`)
    on the same values, with the constants taken once and the inlet angle's sine and cosine
    shared; test/test_model_fast_paths.py checks it against them bit for bit."""
    g, q, q_hr, h_st = float(x[G]), float(x[Q]), float(x[Q_HR]), float(x[H_ST])
    omega = float(omega)
    c = _constants(p)
    dq = q_hr - q
    h = h_st + c.f_0 * dq * abs(dq) - c.f_p1 * q * abs(q)  # eq. (2)
    r, xi, psi, sin_r, tan_r = c.q_r, c.xi, c.psi, c.sin_r, c.tan_r
    a1 = math.asin(max(-1.0, min(1.0, r * g * sin_r)))  # eq. (3)
    sin_a1, cos_a1 = math.sin(a1), math.cos(a1)
    t_g = tan_r * sin_a1 + cos_a1
    p_m = r * q * omega * (xi * (q / g) * t_g - psi * omega)
    throttle = c.two_f_0 * abs(dq)
    dh_q = -throttle - c.two_f_p1 * abs(q)
    da1_dg = r * sin_r / cos_a1
    dt_dg = (tan_r * cos_a1 - sin_a1) * da1_dg
    ratio = q / g
    dpm_dq = r * omega * (2.0 * xi * ratio * t_g - psi * omega)
    dpm_dg = r * q * omega * xi * q * (dt_dg * g - t_g) / (g * g)
    dpm_domega = r * q * (xi * ratio * t_g - 2.0 * psi * omega)
    return h, p_m, np.array([0.0, dh_q, throttle, 1.0]), np.array([dpm_dg, dpm_dq, 0.0, 0.0]), dpm_domega


def rk4_step(f: Callable[[list[float], float], Sequence[float]], x: Sequence[float], h: float) -> list[float]:
    """One classical Runge-Kutta step of dx/dt = f(x, c) over h, where c in {0, 1/2, 1} is the
    stage's fraction of the step (for inputs known in closed form over the step, as the
    converter lag of models.plant). Plain floats: the plant's 19 states are faster as a list."""
    n = len(x)
    k1 = f(x, 0.0)
    k2 = f([x[i] + 0.5 * h * k1[i] for i in range(n)], 0.5)
    k3 = f([x[i] + 0.5 * h * k2[i] for i in range(n)], 0.5)
    k4 = f([x[i] + h * k3[i] for i in range(n)], 1.0)
    return [x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(n)]


def integrate(x: Sequence[float], u: Sequence[float], period_s: float, substeps: int,
              p: PlantSettings) -> np.ndarray:
    """The nonlinear eqs. (1)-(3) over `period_s` with u held: `substeps` classical RK4 steps.

    Parameters
    ----------
    x : sequence of float, length N_STATES
        Initial [g, q, q_hr, h_st] (pu).
    u : sequence of float, length 2
        [g*, omega], held over the period (pu).
    period_s : float
        Integration interval (s).
    substeps : int
        RK4 steps in the interval.
    p : PlantSettings

    Returns
    -------
    numpy.ndarray, shape (N_STATES,)
        The state at the end of the period.
    """
    g_ref, omega = float(u[G_REF]), float(u[OMEGA])
    c = _constants(p)
    t_g, f_0, f_p1, f_p2, hr, kq_den, t_w2, c_s = c.t_g, c.f_0, c.f_p1, c.f_p2, c.hr, c.kq_den, c.t_w2, c.c_s
    speed_term = c.sigma * (omega * omega - 1.0)  # omega is held over the period

    def f(g: float, q: float, q_hr: float, h_st: float) -> tuple[float, float, float, float]:
        """`derivatives` (eqs. (1)-(3)) written out with the constants hoisted."""
        dq = q_hr - q
        h_j = h_st + f_0 * dq * abs(dq)
        h = h_j - f_p1 * q * abs(q)
        return ((g_ref - g) / t_g, (h * hr - speed_term - (q / g) ** 2) / kq_den,
                (1.0 - h_j - f_p2 * q_hr * abs(q_hr)) / t_w2, dq / c_s)

    h = period_s / substeps
    hh, h6 = 0.5 * h, h / 6.0
    g, q, q_hr, h_st = map(float, x)
    for _ in range(substeps):  # rk4_step on the four states, unrolled
        a1, b1, c1, d1 = f(g, q, q_hr, h_st)
        a2, b2, c2, d2 = f(g + hh * a1, q + hh * b1, q_hr + hh * c1, h_st + hh * d1)
        a3, b3, c3, d3 = f(g + hh * a2, q + hh * b2, q_hr + hh * c2, h_st + hh * d2)
        a4, b4, c4, d4 = f(g + h * a3, q + h * b3, q_hr + h * c3, h_st + h * d3)
        g, q, q_hr, h_st = (g + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4), q + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
                            q_hr + h6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4),
                            h_st + h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4))
    return np.array([g, q, q_hr, h_st])


@dataclass(frozen=True)
class _Constants:
    """The parameters of eqs. (1)-(3) as the fast paths (`integrate`, `jacobians`) use them,
    each computed exactly as the component functions compute it."""

    t_g: float
    inv_t_g: float
    minus_inv_t_g: float
    f_0: float
    two_f_0: float
    f_p1: float
    two_f_p1: float
    f_p2: float
    two_f_p2: float
    t_w2: float
    minus_inv_t_w2: float
    c_s: float
    inv_c_s: float
    minus_inv_c_s: float
    hr: float
    sigma: float
    kq_den: float
    kq: float
    q_r: float
    sin_r: float
    tan_r: float
    xi: float
    psi: float


_CONSTANTS: dict[int, tuple[PlantSettings, _Constants]] = {}


def _constants(p: PlantSettings) -> _Constants:
    """The constants of `p`, computed once per settings object (the entry keeps `p` alive, so
    its id is not reused while it is cached)."""
    entry = _CONSTANTS.get(id(p))
    if entry is not None and entry[0] is p:
        return entry[1]
    ww, tb = p.waterway, p.turbine
    kq_den = tb.t_w1_s * tb.q_r_over_q_rt
    c = _Constants(t_g=p.servo.t_g_s, inv_t_g=1.0 / p.servo.t_g_s, minus_inv_t_g=-1.0 / p.servo.t_g_s,
                   f_0=ww.f_0, two_f_0=2.0 * ww.f_0, f_p1=ww.f_p1, two_f_p1=2.0 * ww.f_p1, f_p2=ww.f_p2,
                   two_f_p2=2.0 * ww.f_p2, t_w2=ww.t_w2_s, minus_inv_t_w2=-1.0 / ww.t_w2_s, c_s=ww.c_s_s,
                   inv_c_s=1.0 / ww.c_s_s, minus_inv_c_s=-1.0 / ww.c_s_s, hr=p.h_r_over_h_rt, sigma=tb.sigma,
                   kq_den=kq_den, kq=1.0 / kq_den, q_r=tb.q_r_over_q_rt, sin_r=math.sin(tb.alpha_1r),
                   tan_r=math.tan(tb.alpha_1r), xi=tb.xi, psi=tb.psi)
    if len(_CONSTANTS) >= 64:  # a long sweep makes a settings object per run
        _CONSTANTS.clear()
    _CONSTANTS[id(p)] = (p, c)
    return c
