"""Condensed QP: the states eliminated, x_t = c_t + Γ_t U, over z = [U, ε] (46 variables: 2 × 21 blocks + 4 slacks)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import DF, NU, NX, P_REF, W
from .qp import N_EPS, SOFT_STATES, Layout, StepData


@dataclass
class DenseQp:
    """min ½ z'Hz + f'z + const  s.t.  zlo ≤ z ≤ zhi,  lo ≤ A z ≤ hi."""

    h: np.ndarray
    f: np.ndarray
    a: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    zlo: np.ndarray
    zhi: np.ndarray
    const: float

    def objective(self, z: np.ndarray) -> float:
        return float(0.5 * z @ self.h @ z + self.f @ z + self.const)

    def max_violation(self, z: np.ndarray) -> float:
        az = self.a @ z
        return float(max(0.0, (self.lo - az).max(), (az - self.hi).max(),
                         (self.zlo - z).max(), (z - self.zhi).max()))


class CondensedQp:
    """Builds the dense QP of one step; the constant parts are set up once."""

    def __init__(self, layout: Layout):
        self.layout = layout
        n, nb = layout.n_steps, layout.n_blocks
        t = np.arange(1, n + 1)[:, None]
        self._ia = np.maximum(t - layout.starts[None, :], 0)
        self._ib = np.maximum(t - layout.ends[None, :], 0)
        self.n_z = layout.n_u + N_EPS
        self.n_rows = nb + 2 * n * (len(SOFT_STATES) + 1)
        self._a = np.zeros((self.n_rows, self.n_z))
        self._lo = np.full(self.n_rows, -np.inf)
        self._hi = np.full(self.n_rows, np.inf)
        self._zlo, self._zhi = layout.bounds()
        self._pref_cols = layout.step_block * NU + P_REF
        # slack columns are constant: +ε on lower rows, −ε on upper rows
        row = nb
        for k in range(len(SOFT_STATES) + 1):
            self._a[row:row + n, layout.n_u + k] = 1.0
            self._a[row + n:row + 2 * n, layout.n_u + k] = -1.0
            row += 2 * n

    def prediction(self, data: StepData) -> tuple[np.ndarray, np.ndarray]:
        """(c, Γ): x_t = c_t + Γ_t U for t = 1..N, Γ of shape (N, 6, n_u); c is the response to
        U = 0 (deviation inputs −u_s) and Γ_tj = Σ_{k in block j, k < t} A_d^(t−1−k) B_d."""
        lay = self.layout
        s = np.zeros((lay.n_steps + 1, NX, NU))
        p = data.bd
        for m in range(lay.n_steps):
            s[m + 1] = s[m] + p
            p = data.ad @ p
        gam = (s[self._ia] - s[self._ib]).transpose(0, 2, 1, 3).reshape(lay.n_steps, NX, lay.n_u)
        return data.free_response(lay.n_steps), gam

    def build(self, data: StepData) -> DenseQp:
        lay = self.layout
        n, nb, nu = lay.n_steps, lay.n_blocks, lay.n_u
        c, gam = self.prediction(data)
        h, f, const = lay.input_cost(data.u_prev)
        g_df, g_w = gam[:, DF, :], gam[:, W, :]
        e_w = c[:, W] - data.omega_ref
        h[:nu, :nu] += lay.w_delta_f * g_df.T @ g_df + lay.w_omega * g_w.T @ g_w
        f[:nu] += lay.w_delta_f * g_df.T @ c[:, DF] + lay.w_omega * g_w.T @ e_w
        const += 0.5 * (lay.w_delta_f * c[:, DF] @ c[:, DF] + lay.w_omega * e_w @ e_w)
        a, lo, hi = self._a, self._lo, self._hi
        rate, lo[:nb], hi[:nb] = lay.rate_rows(data.u_prev)
        a[:nb] = rate
        row = nb
        for k, i in enumerate(SOFT_STATES):
            a[row:row + n, :nu] = gam[:, i, :]
            a[row + n:row + 2 * n, :nu] = gam[:, i, :]
            lo[row:row + n] = lay.soft_lo[k] - c[:, i]
            hi[row + n:row + 2 * n] = lay.soft_hi[k] - c[:, i]
            row += 2 * n
        gp, cp = self.p_g_rows(data, c, gam)
        a[row:row + n, :nu] = gp
        a[row + n:row + 2 * n, :nu] = gp
        lo[row:row + n] = lay.soft_lo[-1] - cp
        hi[row + n:row + 2 * n] = lay.soft_hi[-1] - cp
        return DenseQp(h=0.5 * (h + h.T), f=f, a=a.copy(), lo=lo.copy(), hi=hi.copy(), zlo=self._zlo, zhi=self._zhi,
                       const=const)

    def p_g_rows(self, data: StepData, c: np.ndarray, gam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P_g_t = cp_t + Gp_t U for t = 0..N−1 (eq. (5) on x_t and u_t)."""
        lay = self.layout
        c_df, c_u, c_d, c_0 = data.pg_coef
        gp = np.zeros((lay.n_steps, lay.n_u))
        gp[1:] = c_df * gam[:-1, DF, :]
        gp[np.arange(lay.n_steps), self._pref_cols] += c_u
        df = np.concatenate(([data.x0[DF]], c[:-1, DF]))
        return gp, c_df * df + c_d * data.d + c_0
