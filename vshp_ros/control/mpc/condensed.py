"""Condensed QP: the states eliminated, x_t = c_t + Γ_t U, over z = [U, ε] (46 variables: 2 × 21 blocks + 4 slacks)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import DF, NU, NX, P_REF, W
from .qp import N_EPS, SOFT_STATES, Layout, StepData


@dataclass
class DenseQp:
    """min ½ z'Hz + f'z + const  s.t.  zlo ≤ z ≤ zhi,  lo ≤ A z ≤ hi; with the prediction
    x_t = c_t + Γ_t U (t = 1..N) it was built from."""

    h: np.ndarray
    f: np.ndarray
    a: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    zlo: np.ndarray
    zhi: np.ndarray
    const: float
    c: np.ndarray | None = None
    gam: np.ndarray | None = None

    def objective(self, z: np.ndarray) -> float:
        return float(0.5 * z @ self.h @ z + self.f @ z + self.const)

    def max_violation(self, z: np.ndarray) -> float:
        az = self.a @ z
        return float(max(0.0, (self.lo - az).max(), (az - self.hi).max(),
                         (self.zlo - z).max(), (z - self.zhi).max()))

    def states(self, z: np.ndarray) -> np.ndarray:
        """Predicted states x_1..x_N (N × 6) for the solution z: c + Γ U."""
        n, nx, nu = self.gam.shape
        return self.c + (self.gam.reshape(n * nx, nu) @ z[:nu]).reshape(n, nx)


def input_powers(ad: np.ndarray, m: np.ndarray, n: int) -> np.ndarray:
    """[A^0 M, A^1 M, ..., A^n M] (shape (n + 1,) + M.shape) by doubling: each pass multiplies
    the powers found so far by the next A^(2^k) in one batched product (log2 n passes instead
    of n small products)."""
    out = np.empty((n + 1,) + m.shape)
    out[0] = m
    have, p = 1, ad
    while have <= n:
        take = min(have, n + 1 - have)
        np.matmul(p, out[:take], out=out[have:have + take])
        have += take
        if have <= n:
            p = p @ p
    return out


class CondensedQp:
    """Builds the dense QP of one step; the constant parts are set up once."""

    def __init__(self, layout: Layout):
        self.layout = layout
        n, nb, nu = layout.n_steps, layout.n_blocks, layout.n_u
        t = np.arange(1, n + 1)[:, None]
        ia = np.maximum(t - layout.starts[None, :], 0)  # (N, blocks): first/last power of each block
        ib = np.maximum(t - layout.ends[None, :], 0)
        # Γ_t[i, NU j + k] = s[ia_tj][i, k] − s[ib_tj][i, k], as gathers from s flattened (N+1, NX, NU)
        i = np.arange(NX)[None, :, None, None]
        k = np.arange(NU)[None, None, None, :]
        self._ga = ((ia[:, None, :, None] * NX + i) * NU + k).reshape(n, NX, nu)
        self._gb = ((ib[:, None, :, None] * NX + i) * NU + k).reshape(n, NX, nu)
        self.n_z = nu + N_EPS
        self.n_rows = nb + 2 * n * (len(SOFT_STATES) + 1)
        self._a = np.zeros((self.n_rows, self.n_z))
        self._lo = np.full(self.n_rows, -np.inf)
        self._hi = np.full(self.n_rows, np.inf)
        self._zlo, self._zhi = layout.bounds()
        self._pref_cols = layout.step_block * NU + P_REF
        self._a[:nb] = layout.rate_matrix
        # slack columns are constant: +ε on lower rows, −ε on upper rows
        row = nb
        for k in range(len(SOFT_STATES) + 1):
            self._a[row:row + n, nu + k] = 1.0
            self._a[row + n:row + 2 * n, nu + k] = -1.0
            row += 2 * n
        self._soft_rows = [nb + 2 * n * k for k in range(len(SOFT_STATES))]

    def prediction(self, data: StepData) -> tuple[np.ndarray, np.ndarray]:
        """(c, Γ): x_t = c_t + Γ_t U for t = 1..N, Γ of shape (N, 6, n_u); c is the response to
        U = 0 (deviation inputs −u_s) and Γ_tj = Σ_{k in block j, k < t} A_d^(t−1−k) B_d.

        Notes
        -----
        One pass of powers of A_d over M = [B_d, c_d − B_d u_s, x_0 − x_s] (`input_powers`) and
        their running sums s_m = Σ_{k<m} A_d^k M give Γ (the B_d columns, gathered by block) and
        c_t = x_s + A_d^t (x_0 − x_s) + s_t (c_d − B_d u_s).
        """
        lay = self.layout
        n = lay.n_steps
        m = np.empty((NX, NU + 2))
        m[:, :NU] = data.bd
        m[:, NU] = data.cd - data.bd @ data.us
        m[:, NU + 1] = data.x0 - data.xs
        p = input_powers(data.ad, m, n)
        s = np.zeros((n + 1, NX, NU + 2))
        np.cumsum(p[:n], axis=0, out=s[1:])
        sb = np.ascontiguousarray(s[:, :, :NU]).ravel()
        gam = sb[self._ga] - sb[self._gb]
        c = data.xs + p[1:, :, NU + 1] + s[1:, :, NU]
        return c, gam

    def build(self, data: StepData) -> DenseQp:
        lay = self.layout
        n, nb, nu = lay.n_steps, lay.n_blocks, lay.n_u
        c, gam = self.prediction(data)
        h = lay.input_hessian.copy()
        f, const = lay.input_linear(data.u_prev)
        g_df, g_w = gam[:, DF, :], gam[:, W, :]
        e_w = c[:, W] - data.omega_ref
        h[:nu, :nu] += lay.w_delta_f * g_df.T @ g_df + lay.w_omega * g_w.T @ g_w
        f[:nu] += lay.w_delta_f * g_df.T @ c[:, DF] + lay.w_omega * g_w.T @ e_w
        const += 0.5 * (lay.w_delta_f * c[:, DF] @ c[:, DF] + lay.w_omega * e_w @ e_w)
        a, lo, hi = self._a, self._lo, self._hi
        lo[:nb], hi[:nb] = lay.rate_bounds(data.u_prev)
        for k, i in enumerate(SOFT_STATES):
            row = self._soft_rows[k]
            a[row:row + n, :nu] = gam[:, i, :]
            a[row + n:row + 2 * n, :nu] = gam[:, i, :]
            lo[row:row + n] = lay.soft_lo[k] - c[:, i]
            hi[row + n:row + 2 * n] = lay.soft_hi[k] - c[:, i]
        row = nb + 2 * n * len(SOFT_STATES)
        gp, cp = self.p_g_rows(data, c, gam)
        a[row:row + n, :nu] = gp
        a[row + n:row + 2 * n, :nu] = gp
        lo[row:row + n] = lay.soft_lo[-1] - cp
        hi[row + n:row + 2 * n] = lay.soft_hi[-1] - cp
        return DenseQp(h=0.5 * (h + h.T), f=f, a=a.copy(), lo=lo.copy(), hi=hi.copy(), zlo=self._zlo, zhi=self._zhi,
                       const=const, c=c, gam=gam)

    def p_g_rows(self, data: StepData, c: np.ndarray, gam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P_g_t = cp_t + Gp_t U for t = 0..N−1 (eq. (5) on x_t and u_t)."""
        lay = self.layout
        c_df, c_u, c_d, c_0 = data.pg_coef
        gp = np.zeros((lay.n_steps, lay.n_u))
        gp[1:] = c_df * gam[:-1, DF, :]
        gp[np.arange(lay.n_steps), self._pref_cols] += c_u
        df = np.concatenate(([data.x0[DF]], c[:-1, DF]))
        return gp, c_df * df + c_d * data.d + c_0
