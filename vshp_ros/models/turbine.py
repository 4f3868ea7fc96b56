"""Euler turbine equations of the reversible pump-turbine."""

from __future__ import annotations

import math

from ..settings.plant import PlantSettings


def inlet_angle(g: float, p: PlantSettings) -> float:
    """Eq. (3): alpha_1 = asin((Q_R/Q_Rt) g sin(alpha_1R)), clipped to the asin domain."""
    s = p.turbine.q_r_over_q_rt * g * math.sin(p.turbine.alpha_1r)
    return math.asin(max(-1.0, min(1.0, s)))


def flow_rate(q: float, g: float, h: float, omega: float, p: PlantSettings) -> float:
    """Eq. (3): dq/dt = (Q_Rt/Q_R) (h H_R/H_Rt - sigma (omega^2 - 1) - (q/g)^2)/T_w1."""
    t = p.turbine
    return (h * p.h_r_over_h_rt - t.sigma * (omega * omega - 1.0) - (q / g) ** 2) / (
        t.t_w1_s * t.q_r_over_q_rt
    )


def mechanical_power(q: float, g: float, omega: float, p: PlantSettings) -> float:
    """Eq. (3) without the paper's trailing 1/h (see README, corrections):
    P_m = (Q_R/Q_Rt) q omega (xi (q/g)(tan(alpha_1R) sin(alpha_1) + cos(alpha_1)) - psi omega)."""
    t = p.turbine
    a1 = inlet_angle(g, p)
    euler = t.xi * (q / g) * (math.tan(t.alpha_1r) * math.sin(a1) + math.cos(a1)) - t.psi * omega
    return t.q_r_over_q_rt * q * omega * euler
