"""The Kundur two-area system as a centre-of-inertia model with a hydro governor per unit.

Quantities are on the grid base S_sys (the other units' total rating); the VSHP's power
enters scaled by S_v/S_sys. Governor and turbine limits are not modelled (small signals).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ..settings.plant import GovernorSettings, GridSettings

GOVERNOR_STATES = 3  # transient-droop lead-lag, gate, water column


def governor_rates(z: float, gate: float, w: float, delta_f: float,
                   gov: GovernorSettings) -> tuple[float, float, float, float]:
    """Transient-droop hydro governor and turbine of one unit (Kundur, Fig. 9.10/9.12), on the
    unit's own base, driven by the grid frequency deviation:
      gate* = -(1/R_p) (1 + s T_R)/(1 + s T_R R_T/R_p) delta_f,  gate = gate*/(1 + s T_G),
      dP_m = (1 - s T_W)/(1 + s T_W/2) gate.
    Returns (dz/dt, dgate/dt, dw/dt, dP_m)."""
    t_2 = gov.t_r_s * gov.r_t / gov.r_p
    u = -delta_f / gov.r_p
    lead = gov.t_r_s / t_2
    gate_ref = lead * u + (1.0 - lead) * z
    dp_m = 3.0 * w - 2.0 * gate
    return (u - z) / t_2, (gate_ref - gate) / gov.t_g_s, (gate - w) / (0.5 * gov.t_w_s), dp_m


#: governors(x, u, weights) -> ([dz/dt, dgate/dt, dw/dt] of every unit, sum of weight_i dP_m,i)
GovernorBlock = Callable[[Sequence[float], float, Sequence[float]], tuple[list[float], float]]


def governor_block(gov: GovernorSettings, first: int, n_units: int) -> GovernorBlock:
    """`governor_rates` of `n_units` units whose (z, gate, w) are x[first:first + 3 n_units], all
    driven by the same u = -delta_f/R_p, and their power on the grid base (each dP_m,i weighted by
    the unit's connected share): one call of straight-line code, generated once per grid, since
    the plant's right-hand side calls it eight times a tick. It computes what `governor_rates`
    computes, operation by operation, and sums the weighted powers in the units' order
    (test/test_model_fast_paths.py checks the plant's rates bit for bit)."""
    t_2 = gov.t_r_s * gov.r_t / gov.r_p
    lead = gov.t_r_s / t_2
    env = {"t_2": t_2, "lead": lead, "lag": 1.0 - lead, "t_g": gov.t_g_s, "half_t_w": 0.5 * gov.t_w_s}
    lines = ["def governors(x, u, weights):"]
    rates, powers = [], ["0.0"]
    for i in range(n_units):
        k = first + GOVERNOR_STATES * i
        lines.append(f"    z{i}, gate{i}, w{i} = x[{k}], x[{k + 1}], x[{k + 2}]")
        rates += [f"(u - z{i}) / t_2", f"(lead * u + lag * z{i} - gate{i}) / t_g", f"(gate{i} - w{i}) / half_t_w"]
        powers.append(f"weights[{i}] * (3.0 * w{i} - 2.0 * gate{i})")
    lines.append(f"    return [{', '.join(rates)}], {' + '.join(powers)}")
    exec(compile("\n".join(lines) + "\n", f"<governors of {n_units} units>", "exec"), env)  # numbers only
    return env["governors"]


def frequency_rate(h_sys_s: float, dp_units: float, dp_vshp: float, dp_load: float,
                   delta_f: float, d_l: float) -> float:
    """Centre-of-inertia swing equation on the grid base (docs/architecture.md §7; paper eq. (6) with the
    sign convention delta_f = f - f*):
      2 H_sys d(delta_f)/dt = sum dP_m,i + (S_v/S_sys)(P_g - P_g0) - dP_load - D_l delta_f,
    where `dp_vshp` is already scaled to the grid base."""
    return (dp_units + dp_vshp - dp_load - d_l * delta_f) / (2.0 * h_sys_s)


@dataclass
class GridUnit:
    """One other generating unit; `online` is the fraction still connected after trips."""

    name: str
    s_mva: float
    h_s: float
    online: float = 1.0


class GridNetwork:
    """Which units are connected, and the load change: the slow-changing grid data."""

    def __init__(self, grid: GridSettings):
        self.settings = grid
        self.units = [GridUnit(name, u.s_mva, u.h_s) for name, u in grid.units.items()]
        self.dp_load = 0.0  # load change plus generation lost, on S_sys
        self._refresh()

    def _refresh(self) -> None:
        s_sys = self.settings.s_sys_mva
        self._h_sys = sum(u.online * u.h_s * u.s_mva for u in self.units) / s_sys
        self._weights = [u.online * u.s_mva / s_sys for u in self.units]

    def unit(self, name: str) -> GridUnit:
        for u in self.units:
            if u.name == name:
                return u
        raise KeyError(f"no unit '{name}' in grid.units ({', '.join(u.name for u in self.units)})")

    def h_sys(self) -> float:
        """Inertia of the connected units on the grid base S_sys."""
        return self._h_sys

    def weights(self) -> list[float]:
        """Each unit's connected rating as a share of S_sys (scales its governor's dP_m)."""
        return self._weights

    def add_load(self, mw: float) -> None:
        self.dp_load += mw / self.settings.s_sys_mva

    def trip(self, name: str, lost_mw: float, fraction: float) -> None:
        """Loss of `fraction` of unit `name`: its generation `lost_mw` and that share of its
        inertia and governor response."""
        unit = self.unit(name)
        unit.online *= 1.0 - fraction
        self.dp_load += lost_mw / self.settings.s_sys_mva
        self._refresh()
