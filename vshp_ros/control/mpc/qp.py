"""The QP of the paper's (objfunk)-(constr), shared by the condensed and the sparse form.

Decision variables: the block inputs U = [P_g*_0, g*_0, P_g*_1, g*_1, ...] (21 blocks) and one
slack per soft quantity over the horizon, ε = [ε_q, ε_h_st, ε_ω, ε_P_g] (the sparse form adds
the states x_1..x_N in front). Cost, all (1/2) w (·)^2:
  Σ_{t=1..N} w_Δf Δf_t² + w_ω (ω_t − ω*)²  +  Σ_{t=0..N-1} w_P (P_g*_t − P_g0)²
  + Σ_blocks w_Δg (Δg*)² + w_ΔP (ΔP_g*)²  +  Σ_i S_i ε_i².
Hard: P_g* and g* ranges, |Δg*| ≤ δ at every block boundary and from the applied g*.
Soft: lo_i − ε_i ≤ x_t,i ≤ hi_i + ε_i for q, h_st, ω (t = 1..N) and P_g (t = 0..N−1),
P_g = c_Δf Δf + c_P P_g* + c_d P_pb + c_0 (eq. (5) with the k_d loop solved; while the VSG is
saturated, the converter limit).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ...settings.mpc import MpcSettings
from ...settings.plant import SharedSettings
from .model import G_REF, H_ST, NU, NX, P_REF, Q, W

SOFT_STATES = (Q, H_ST, W)
EPS_Q, EPS_H_ST, EPS_OMEGA, EPS_P_G = range(4)
N_EPS = 4


@dataclass(frozen=True)
class Layout:
    """Dimensions, weights and limits of the QP (fixed for a run)."""

    n_steps: int
    blocks: tuple[int, ...]
    w_delta_f: float
    w_omega: float
    w_p_ref: float
    w_dg: float
    w_dp: float
    p_g0: float
    soft_lo: tuple[float, float, float, float]
    soft_hi: tuple[float, float, float, float]
    soft_cost: tuple[float, float, float, float]
    p_ref_lo: float
    p_ref_hi: float
    g_lo: float
    g_hi: float
    dg_max: float

    @classmethod
    def from_settings(cls, shared: SharedSettings, s: MpcSettings) -> Layout:
        sl, c, lim, conv = s.slack, s.cost, s.limits, shared.plant.converter
        return cls(
            n_steps=s.horizon.n_steps, blocks=tuple(s.horizon.blocks),
            w_delta_f=c.delta_f, w_omega=c.omega, w_p_ref=c.p_g_ref, w_dg=c.delta_g_ref, w_dp=c.delta_p_g_ref,
            p_g0=shared.plant.rating.p_g0,
            soft_lo=(sl.q_min, sl.h_st_min, sl.omega_min, conv.p_min),
            soft_hi=(sl.q_max, sl.h_st_max, sl.omega_max, conv.p_max),
            soft_cost=(sl.q_cost, sl.h_st_cost, sl.omega_cost, sl.p_g_cost),
            p_ref_lo=lim.p_g_ref_min, p_ref_hi=lim.p_g_ref_max,
            g_lo=lim.g_ref_min, g_hi=lim.g_ref_max, dg_max=lim.delta_g_ref_max,
        )

    @property
    def n_blocks(self) -> int:
        return len(self.blocks)

    @property
    def n_u(self) -> int:
        return NU * self.n_blocks

    @property
    def starts(self) -> np.ndarray:
        return np.concatenate(([0], np.cumsum(self.blocks)[:-1]))

    @property
    def ends(self) -> np.ndarray:
        return np.cumsum(self.blocks)

    @property
    def step_block(self) -> np.ndarray:
        """Block index of each step t = 0..N−1."""
        return np.repeat(np.arange(self.n_blocks), self.blocks)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Simple bounds of [U, ε]."""
        lo = np.concatenate((np.tile([self.p_ref_lo, self.g_lo], self.n_blocks), np.zeros(N_EPS)))
        hi = np.concatenate((np.tile([self.p_ref_hi, self.g_hi], self.n_blocks), np.full(N_EPS, np.inf)))
        return lo, hi

    @cached_property
    def input_hessian(self) -> np.ndarray:
        """H of the input, input-rate and slack terms over [U, ε] (constant for a run; read-only)."""
        nb, nu = self.n_blocks, self.n_u
        h = np.zeros((nu + N_EPS, nu + N_EPS))
        lengths = np.asarray(self.blocks, dtype=float)
        ip = np.arange(nb) * NU + P_REF
        h[ip, ip] += self.w_p_ref * lengths
        diff = np.eye(nb) - np.eye(nb, k=-1)
        for k, w in ((P_REF, self.w_dp), (G_REF, self.w_dg)):
            idx = np.arange(nb) * NU + k
            h[np.ix_(idx, idx)] += w * diff.T @ diff
        e = nu + np.arange(N_EPS)
        h[e, e] = self.soft_cost
        h.flags.writeable = False
        return h

    def input_linear(self, u_prev: np.ndarray) -> tuple[np.ndarray, float]:
        """(f, constant) of the input, input-rate and slack terms over [U, ε]."""
        nb, nu = self.n_blocks, self.n_u
        f = np.zeros(nu + N_EPS)
        lengths = np.asarray(self.blocks, dtype=float)
        ip = np.arange(nb) * NU + P_REF
        f[ip] -= self.w_p_ref * lengths * self.p_g0
        const = 0.5 * self.w_p_ref * lengths.sum() * self.p_g0**2
        for k, w in ((P_REF, self.w_dp), (G_REF, self.w_dg)):
            f[k] -= w * u_prev[k]  # block 0's entry
            const += 0.5 * w * u_prev[k] ** 2
        return f, const

    def input_cost(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(H, f, constant) of the input, input-rate and slack terms over [U, ε]."""
        f, const = self.input_linear(u_prev)
        return self.input_hessian.copy(), f, const

    @cached_property
    def rate_matrix(self) -> np.ndarray:
        """Rows g*_j − g*_{j−1} over [U, ε] (g*_{−1} enters the bounds; constant; read-only)."""
        nb = self.n_blocks
        a = np.zeros((nb, self.n_u + N_EPS))
        idx = np.arange(nb) * NU + G_REF
        a[np.arange(nb), idx] = 1.0
        a[np.arange(1, nb), idx[:-1]] = -1.0
        a.flags.writeable = False
        return a

    def rate_bounds(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of `rate_matrix`: |g*_j − g*_{j−1}| ≤ δ, with g*_{−1} the applied g*."""
        nb = self.n_blocks
        lo = np.full(nb, -self.dg_max)
        hi = np.full(nb, self.dg_max)
        lo[0] += u_prev[G_REF]
        hi[0] += u_prev[G_REF]
        return lo, hi

    def rate_rows(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """|g*_j − g*_{j−1}| ≤ δ, with g*_{−1} the applied g*: rows over [U, ε] and bounds."""
        return (self.rate_matrix.copy(), *self.rate_bounds(u_prev))


@dataclass
class StepData:
    """What one MPC step's QP depends on: the discrete model around (x_s, u_s), the initial
    state x_0, the disturbance P_pb, ω*, the applied inputs and the P_g coefficients."""

    ad: np.ndarray
    bd: np.ndarray
    cd: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    x0: np.ndarray
    d: float
    omega_ref: float
    u_prev: np.ndarray
    pg_coef: tuple[float, float, float, float]

    def free_response(self, n_steps: int) -> np.ndarray:
        """Absolute states x_1..x_N with U = 0 (rows t = 1..N)."""
        out = np.empty((n_steps, NX))
        dx = self.x0 - self.xs
        drift = self.cd - self.bd @ self.us
        for t in range(n_steps):
            dx = self.ad @ dx + drift
            out[t] = dx
        return out + self.xs

    def simulate(self, layout: Layout, z: np.ndarray) -> np.ndarray:
        """States x_1..x_N of the linear model for the block inputs in z."""
        u = z[: layout.n_u].reshape(layout.n_blocks, NU)[layout.step_block]
        out = np.empty((layout.n_steps, NX))
        dx = self.x0 - self.xs
        for t in range(layout.n_steps):
            dx = self.ad @ dx + self.bd @ (u[t] - self.us) + self.cd
            out[t] = dx
        return out + self.xs


def expand(layout: Layout, z: np.ndarray) -> np.ndarray:
    """Per-step inputs (N × 2) from the block inputs in z."""
    return z[: layout.n_u].reshape(layout.n_blocks, NU)[layout.step_block]


def violations(layout: Layout, data: StepData, z: np.ndarray) -> dict[str, float]:
    """Largest violation of each hard constraint by solution z (0 when met)."""
    u = z[: layout.n_u].reshape(layout.n_blocks, NU)
    g = np.concatenate(([data.u_prev[G_REF]], u[:, G_REF]))
    return {
        "p_g_ref_range": float(max(0.0, (layout.p_ref_lo - u[:, P_REF]).max(), (u[:, P_REF] - layout.p_ref_hi).max())),
        "g_ref_range": float(max(0.0, (layout.g_lo - u[:, G_REF]).max(), (u[:, G_REF] - layout.g_hi).max())),
        "g_ref_rate": float(max(0.0, (np.abs(np.diff(g)) - layout.dg_max).max())),
        "slack_sign": float(max(0.0, -z[layout.n_u:].min())),
    }
