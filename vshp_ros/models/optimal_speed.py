"""Best-efficiency turbine speed as a function of the output power."""

from __future__ import annotations

from ..settings.plant import OptimalSpeedSettings


def optimal_speed(p_g: float, p: OptimalSpeedSettings) -> float:
    """Eq. (8): omega*(P_g), piecewise linear (with the default knots:
    1 + 0.6 (P_g - 0.85) above 0.85; 1 + 0.3 (P_g - 0.85) on [0.73, 0.85];
    0.964 + 0.15 (P_g - 0.73) below 0.73)."""
    xs, ys = p.knots_p_g, p.knots_omega
    if p_g <= xs[0]:
        return ys[0] + p.slope_below * (p_g - xs[0])
    for (x0, y0), (x1, y1) in zip(zip(xs, ys, strict=True), zip(xs[1:], ys[1:], strict=True), strict=False):
        if p_g <= x1:
            return y0 + (y1 - y0) * (p_g - x0) / (x1 - x0)
    return ys[-1] + p.slope_above * (p_g - xs[-1])

