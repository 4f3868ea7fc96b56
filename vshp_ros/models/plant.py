"""The whole plant and grid as one ODE, integrated over a tick with the commands held.

State x = [g, q, q_hr, h_st, omega, delta_f, angle, (z, gate, w) per other unit]. The
converter power P_g is advanced with its exact lag solution, so the explicit RK4 step is not
limited by the fast converter pole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..settings.plant import SharedSettings
from . import hydraulics as hyd
from .converter import clip_command, converter_power
from .generator import speed_rate
from .grid import GOVERNOR_STATES, GridNetwork, frequency_rate, governor_rates
from .optimal_speed import optimal_speed
from .steady_state import hydraulic_steady_state
from .turbine import mechanical_power
from .waterway import turbine_head

# the hydraulic block of models.hydraulics first, then the rotor and the grid
G, Q, Q_HR, H_ST = hyd.G, hyd.Q, hyd.Q_HR, hyd.H_ST
OMEGA, DELTA_F, ANGLE = range(hyd.N_STATES, hyd.N_STATES + 3)
N_PLANT = hyd.N_STATES + 3
STATE_NAMES = (*hyd.STATES, "omega", "delta_f", "angle")  # x[:N_PLANT], by index


@dataclass
class Outputs:
    """Algebraic values at the current state."""

    h: float
    p_m: float
    rocof: float
    omega_ref: float
    dp_units: float


class PlantModel:
    """Right-hand side and integrator of the plant and grid."""

    def __init__(self, shared: SharedSettings):
        self.s = shared
        self.network = GridNetwork(shared.grid)
        self.vshp_scale = shared.plant.rating.s_v_mva / shared.grid.s_sys_mva
        self.p_g0 = shared.plant.rating.p_g0
        self.two_pi_f0 = 2.0 * math.pi * shared.plant.rating.f_nominal_hz
        self.n_units = len(self.network.units)

    # -- initial point ---------------------------------------------------------------------
    def stationary_state(self, p_g: float | None = None) -> tuple[list[float], float]:
        """State and P_g at the stationary point for output `p_g` (default P_g0), with
        omega at its optimum omega*(P_g) of eq. (8) and the grid at nominal frequency."""
        p_g = self.p_g0 if p_g is None else p_g
        omega = optimal_speed(p_g, self.s.plant.optimal_speed)
        hp = hydraulic_steady_state(p_g, omega, self.s.plant)
        x = [0.0] * (N_PLANT + GOVERNOR_STATES * self.n_units)
        x[:hyd.N_STATES] = hp.state().tolist()
        x[OMEGA] = omega
        return x, p_g

    # -- dynamics --------------------------------------------------------------------------
    def rates(self, x: list[float], p_g: float, g_ref: float) -> tuple[list[float], Outputs]:
        """dx/dt at state x with converter power p_g and guide vane reference g_ref:
        eqs. (1)-(4) for the plant, the centre-of-inertia grid and the unit governors."""
        s = self.s.plant
        g, q, q_hr, h_st, omega, delta_f = x[G], x[Q], x[Q_HR], x[H_ST], x[OMEGA], x[DELTA_F]
        h = turbine_head(h_st, q, q_hr, s.waterway)
        p_m = mechanical_power(q, g, omega, s)
        omega_ref = optimal_speed(p_g, s.optimal_speed)
        dx = [
            *hyd.derivatives(g, q, q_hr, h_st, g_ref, omega, s, h),
            speed_rate(omega, p_m, p_g, omega_ref, s.generator.h_s, s.generator.d),
            0.0,
            self.two_pi_f0 * delta_f,
        ]
        gov = self.s.grid.governor
        dp_units = 0.0
        for i, weight in enumerate(self.network.weights()):
            k = N_PLANT + GOVERNOR_STATES * i
            dz, dgate, dw, dp_m = governor_rates(x[k], x[k + 1], x[k + 2], delta_f, gov)
            dx += [dz, dgate, dw]
            dp_units += weight * dp_m
        rocof = frequency_rate(self.network.h_sys(), dp_units, self.vshp_scale * (p_g - self.p_g0),
                               self.network.dp_load, delta_f, self.s.grid.d_l)
        dx[DELTA_F] = rocof
        return dx, Outputs(h=h, p_m=p_m, rocof=rocof, omega_ref=omega_ref, dp_units=dp_units)

    def advance(self, x: list[float], p_g: float, g_ref: float, p_g_cmd: float,
                dt: float, substeps: int) -> tuple[list[float], float]:
        """Integrate [t, t + dt) holding g_ref and the converter command (zero-order hold):
        classical RK4 on x (models.hydraulics.rk4_step), the exact lag solution for P_g at each
        stage. Returns (x, P_g) at t + dt."""
        c = self.s.plant.converter
        cmd = clip_command(p_g_cmd, c.p_min, c.p_max)
        h = dt / substeps
        pg = p_g
        for _ in range(substeps):
            stage_pg = {0.0: pg, 0.5: converter_power(pg, cmd, 0.5 * h, c.t_c_s),
                        1.0: converter_power(pg, cmd, h, c.t_c_s)}
            x = hyd.rk4_step(lambda z, frac, stage_pg=stage_pg: self.rates(z, stage_pg[frac], g_ref)[0], x, h)
            pg = stage_pg[1.0]
        return x, pg
