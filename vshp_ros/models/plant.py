"""The whole plant and grid as one ODE, integrated over a tick with the commands held.

State x = [g, q, q_hr, h_st, omega, delta_f, angle, (z, gate, w) per other unit]. The
converter power P_g is advanced with its exact lag solution, so the explicit RK4 step is not
limited by the fast converter pole.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache

from ..settings.plant import SharedSettings
from . import hydraulics as hyd
from .converter import clip_command, converter_power
from .grid import GOVERNOR_STATES, GridNetwork, governor_block
from .optimal_speed import optimal_speed
from .steady_state import hydraulic_steady_state

# the hydraulic block of models.hydraulics first, then the rotor and the grid
G, Q, Q_HR, H_ST = hyd.G, hyd.Q, hyd.Q_HR, hyd.H_ST
OMEGA, DELTA_F, ANGLE = range(hyd.N_STATES, hyd.N_STATES + 3)
N_PLANT = hyd.N_STATES + 3
STATE_NAMES = (*hyd.STATES, "omega", "delta_f", "angle")  # x[:N_PLANT], by index


@cache
def _rk4_arithmetic(n: int) -> tuple[Callable[..., list[float]], Callable[..., list[float]]]:
    """(stage, combine) for states of length n: stage(x, k, h) = x + h k and
    combine(x, k1, k2, k3, k4, h6) = x + h6 (k1 + 2 k2 + 2 k3 + k4), element by element, as
    straight-line code generated once per length: a third of the cost of the same list
    comprehension over zip, and the same operations in the same order."""
    stage = ", ".join(f"x[{i}] + h * k[{i}]" for i in range(n))
    combine = ", ".join(f"x[{i}] + h6 * (k1[{i}] + 2.0 * k2[{i}] + 2.0 * k3[{i}] + k4[{i}])" for i in range(n))
    src = (f"def stage(x, k, h):\n    return [{stage}]\n"
           f"def combine(x, k1, k2, k3, k4, h6):\n    return [{combine}]\n")
    env: dict = {}
    exec(compile(src, f"<rk4 of {n} states>", "exec"), env)  # indices only
    return env["stage"], env["combine"]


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
        self.n_states = N_PLANT + GOVERNOR_STATES * self.n_units
        self._rhs = self._make_rhs()

    # -- initial point ---------------------------------------------------------------------
    def stationary_state(self, p_g: float | None = None) -> tuple[list[float], float]:
        """State and P_g at the stationary point for output `p_g` (default P_g0), with
        omega at its optimum omega*(P_g) of eq. (8) and the grid at nominal frequency."""
        p_g = self.p_g0 if p_g is None else p_g
        omega = optimal_speed(p_g, self.s.plant.optimal_speed)
        hp = hydraulic_steady_state(p_g, omega, self.s.plant)
        x = [0.0] * self.n_states
        x[:hyd.N_STATES] = hp.state().tolist()
        x[OMEGA] = omega
        return x, p_g

    # -- dynamics --------------------------------------------------------------------------
    def _make_rhs(self) -> Callable[[Sequence[float], float, float], tuple]:
        """The right-hand side of eqs. (1)-(4), (6) and (8) with the unit governors, as one
        closure over the constant parameters: the plant ticks call it eight times a tick, so it
        reads no settings attribute, builds no intermediate list and no dataclass. It computes
        exactly what the component functions compute, operation by operation (models.servo,
        models.waterway, models.turbine, models.generator, models.grid, models.optimal_speed):
        test/test_model_fast_paths.py checks it against their composition bit for bit.

        Returns (dx/dt, h, P_m, rocof, omega*, dP_units); the grid's load, inertia and unit
        weights are read at each call (events change them)."""
        s, net = self.s.plant, self.network
        ww, tb, gen, gov = s.waterway, s.turbine, s.generator, self.s.grid.governor
        f_0, f_p1, f_p2, t_w2, c_s = ww.f_0, ww.f_p1, ww.f_p2, ww.t_w2_s, ww.c_s_s
        t_g = s.servo.t_g_s
        q_r, hr, sigma = tb.q_r_over_q_rt, s.h_r_over_h_rt, tb.sigma
        sin_r, tan_r, xi, psi = math.sin(tb.alpha_1r), math.tan(tb.alpha_1r), tb.xi, tb.psi
        kq_den = tb.t_w1_s * tb.q_r_over_q_rt
        two_h_s, d_gen = 2.0 * gen.h_s, gen.d
        two_pi_f0, vshp_scale, p_g0, d_l = self.two_pi_f0, self.vshp_scale, self.p_g0, self.s.grid.d_l
        os_ = s.optimal_speed
        knots = tuple(zip(os_.knots_p_g, os_.knots_omega, strict=True))
        segments = tuple((x0, y0, x1, y1 - y0, x1 - x0) for (x0, y0), (x1, y1) in itertools.pairwise(knots))
        x_first, y_first, x_last, y_last = knots[0][0], knots[0][1], knots[-1][0], knots[-1][1]
        slope_below, slope_above = os_.slope_below, os_.slope_above
        r_p = gov.r_p
        governors = governor_block(gov, N_PLANT, self.n_units)
        asin, sin, cos = math.asin, math.sin, math.cos

        def rhs(x: Sequence[float], p_g: float, g_ref: float) -> tuple:
            g, q, q_hr, h_st, omega, delta_f = x[G], x[Q], x[Q_HR], x[H_ST], x[OMEGA], x[DELTA_F]
            dq = q_hr - q
            h_j = h_st + f_0 * dq * abs(dq)  # eq. (2)
            h = h_j - f_p1 * q * abs(q)
            s1 = q_r * g * sin_r  # eq. (3); clipped to [-1, 1] as max(-1, min(1, s1)) does, NaN to 1
            s1 = s1 if s1 < 1.0 else 1.0
            a1 = asin(s1 if s1 > -1.0 else -1.0)
            p_m = q_r * q * omega * (xi * (q / g) * (tan_r * sin(a1) + cos(a1)) - psi * omega)
            if p_g <= x_first:  # eq. (8)
                omega_ref = y_first + slope_below * (p_g - x_first)
            else:
                for x0, y0, x1, dy, dx_ in segments:
                    if p_g <= x1:
                        omega_ref = y0 + dy * (p_g - x0) / dx_
                        break
                else:
                    omega_ref = y_last + slope_above * (p_g - x_last)
            dx = [(g_ref - g) / t_g,  # eq. (1)
                  (h * hr - sigma * (omega * omega - 1.0) - (q / g) ** 2) / kq_den,  # eq. (3)
                  (1.0 - h_j - f_p2 * q_hr * abs(q_hr)) / t_w2,  # eq. (2)
                  dq / c_s,
                  (p_m - p_g - d_gen * (omega - omega_ref) * omega) / (two_h_s * omega),  # eq. (4)
                  0.0,
                  two_pi_f0 * delta_f]
            gov_dx, dp_units = governors(x, -delta_f / r_p, net._weights)  # the unit governors (models.grid)
            dx += gov_dx
            rocof = (dp_units + vshp_scale * (p_g - p_g0) - net.dp_load - d_l * delta_f) / (2.0 * net._h_sys)
            dx[DELTA_F] = rocof  # eq. (6)
            return dx, h, p_m, rocof, omega_ref, dp_units

        return rhs

    def rates(self, x: list[float], p_g: float, g_ref: float) -> tuple[list[float], Outputs]:
        """dx/dt at state x with converter power p_g and guide vane reference g_ref:
        eqs. (1)-(4) for the plant, the centre-of-inertia grid and the unit governors."""
        dx, h, p_m, rocof, omega_ref, dp_units = self._rhs(x, p_g, g_ref)
        return dx, Outputs(h=h, p_m=p_m, rocof=rocof, omega_ref=omega_ref, dp_units=dp_units)

    def advance(self, x: list[float], p_g: float, g_ref: float, p_g_cmd: float,
                dt: float, substeps: int, k1: list[float] | None = None) -> tuple[list[float], float]:
        """Integrate [t, t + dt) holding g_ref and the converter command (zero-order hold):
        classical RK4 on x (as models.hydraulics.rk4_step, inlined), the exact lag solution for
        P_g at each stage (models.converter). Returns (x, P_g) at t + dt.

        `k1`: dx/dt at (x, p_g, g_ref) when the caller has it already (`rates` at the same
        point and the same grid), the first stage's slope; computed when None."""
        c = self.s.plant.converter
        cmd = clip_command(p_g_cmd, c.p_min, c.p_max)
        h = dt / substeps
        hh, h6 = 0.5 * h, h / 6.0
        rhs = self._rhs
        if len(x) != self.n_states:
            raise ValueError(f"plant state of length {len(x)}, not {self.n_states}")
        stage, combine = _rk4_arithmetic(self.n_states)
        pg = p_g
        for i in range(substeps):
            pg_half, pg_end = converter_power(pg, cmd, 0.5 * h, c.t_c_s), converter_power(pg, cmd, h, c.t_c_s)
            if i or k1 is None:
                k1 = rhs(x, pg, g_ref)[0]
            k2 = rhs(stage(x, k1, hh), pg_half, g_ref)[0]
            k3 = rhs(stage(x, k2, hh), pg_half, g_ref)[0]
            k4 = rhs(stage(x, k3, h), pg_end, g_ref)[0]
            x = combine(x, k1, k2, k3, k4, h6)
            pg = pg_end
        return x, pg
