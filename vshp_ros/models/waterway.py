"""Headrace tunnel, surge tank and penstock heads (inelastic water columns)."""

from __future__ import annotations

from ..settings.plant import WaterwaySettings


def junction_head(h_st: float, q: float, q_hr: float, f_0: float) -> float:
    """Eq. (2): head at the surge tank junction, h_j = h_st + f_0 dq|dq| with dq = q_hr - q
    (signed throttle loss: flow into the tank raises the junction head)."""
    dq = q_hr - q
    return h_st + f_0 * dq * abs(dq)


def turbine_head(h_st: float, q: float, q_hr: float, p: WaterwaySettings) -> float:
    """Eq. (2): head over the turbine, h = h_j - f_p1 q|q|."""
    return junction_head(h_st, q, q_hr, p.f_0) - p.f_p1 * q * abs(q)


def surge_tank_rate(q: float, q_hr: float, c_s_s: float) -> float:
    """Eq. (2): dh_st/dt = (q_hr - q)/C_s."""
    return (q_hr - q) / c_s_s


def headrace_flow_rate(h_st: float, q: float, q_hr: float, p: WaterwaySettings) -> float:
    """Eq. (2): dq_hr/dt = (1 - h_j - f_p2 q_hr|q_hr|)/T_w2 (reservoir head 1 pu)."""
    h_j = junction_head(h_st, q, q_hr, p.f_0)
    return (1.0 - h_j - p.f_p2 * q_hr * abs(q_hr)) / p.t_w2_s
