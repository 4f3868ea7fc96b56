"""Sparse QP for OSQP: z = [x_1..x_N, U, ε] with the model as equality rows, l ≤ A z ≤ u.

The sparsity pattern is fixed (A_d and B_d stored dense), so each step only the values of A,
q, l and u change: `pattern()` once, `values(data)` every step, in the same entry order.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .model import DF, NU, NX, P_REF, W
from .qp import EPS_P_G, N_EPS, SOFT_STATES, Layout, StepData


class SparseQp:
    def __init__(self, layout: Layout):
        self.layout = layout
        n, nb, nu = layout.n_steps, layout.n_blocks, layout.n_u
        self.n_x = NX * n
        self.n_z = self.n_x + nu + N_EPS
        self._iu = self.n_x + layout.step_block * NU  # column of P_g*_{b(t)} for t = 0..N−1
        self._ie = self.n_x + nu
        rows, cols, vals = [], [], []
        r = 0

        def add(rr, cc, vv):
            rr, cc, vv = np.broadcast_arrays(rr, cc, np.asarray(vv, dtype=float))
            rows.append(rr.ravel())
            cols.append(cc.ravel())
            vals.append(vv.ravel())

        t, i = np.meshgrid(np.arange(n), np.arange(NX), indexing="ij")
        add(NX * t + i, NX * t + i, 1.0)  # x_{t+1}
        self.n_const = sum(len(v) for v in vals)
        # placeholders for −A_d (t ≥ 1) and −B_d (t ≥ 0): filled by values()
        t, i, j = np.meshgrid(np.arange(1, n), np.arange(NX), np.arange(NX), indexing="ij")
        add(NX * t + i, NX * (t - 1) + j, 0.0)
        t, i, k = np.meshgrid(np.arange(n), np.arange(NX), np.arange(NU), indexing="ij")
        add(NX * t + i, self._iu[t] + k, 0.0)
        r = NX * n
        # P_g rows (c_Δf on Δf_t for t ≥ 1, c_P on P_g*_b(t)), lower then upper
        self._pg_row = r
        for side in range(2):
            tt = np.arange(1, n)
            add(r + side * n + tt, NX * (tt - 1) + DF, 0.0)
        for side in range(2):
            tt = np.arange(n)
            add(r + side * n + tt, self._iu[tt] + P_REF, 0.0)
        add(r + np.arange(n), self._ie + EPS_P_G, 1.0)
        add(r + n + np.arange(n), self._ie + EPS_P_G, -1.0)
        r += 2 * n
        # rate rows
        rate, _, _ = layout.rate_rows(np.zeros(NU))
        rr, cc = np.nonzero(rate)
        add(r + rr, self.n_x + cc, rate[rr, cc])
        self._rate_row = r
        r += nb
        # soft state rows
        self._soft_row = r
        for k, s in enumerate(SOFT_STATES):
            tt = np.arange(n)
            for sign in (1.0, -1.0):
                add(r + tt, NX * tt + s, 1.0)
                add(r + tt, np.full(n, self._ie + k), sign)
                r += n
        # simple bounds on U and ε
        self._bound_row = r
        add(r + np.arange(nu + N_EPS), self.n_x + np.arange(nu + N_EPS), 1.0)
        r += nu + N_EPS
        self.n_rows = r
        rows_a, cols_a, vals_a = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        # entry order -> CSC data order, found by tagging every entry with its index
        tag = sp.csc_matrix((np.arange(1, len(vals_a) + 1, dtype=float), (rows_a, cols_a)),
                            shape=(self.n_rows, self.n_z))
        tag.sort_indices()
        self._perm = tag.data.astype(int) - 1
        self._struct = tag
        self._vals = vals_a
        self._p = self._cost()

    def _cost(self) -> sp.csc_matrix:
        """P (upper triangle): Δf and ω weights on the states, the input and slack terms."""
        lay = self.layout
        diag = np.zeros(self.n_x)
        diag[DF::NX] = lay.w_delta_f
        diag[W::NX] = lay.w_omega
        h_in, _, _ = lay.input_cost(np.zeros(NU))
        p = sp.block_diag((sp.diags(diag), sp.csc_matrix(h_in)), format="csc")
        return sp.triu(p, format="csc")

    def pattern(self) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """(P upper triangle, A with the pattern of every step)."""
        a = self._struct.copy()
        a.data = self._vals[self._perm].copy()
        return self._p, a

    def values(self, data: StepData) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """(A data in CSC order, q, l, u, constant of the objective) for one step."""
        lay = self.layout
        n = lay.n_steps
        vals = self._vals.copy()
        c_df, c_u, c_d, c_0 = data.pg_coef
        k = self.n_const
        na, nbd = (n - 1) * NX * NX, n * NX * NU
        vals[k:k + na] = -np.tile(data.ad, (n - 1, 1, 1)).ravel()
        vals[k + na:k + na + nbd] = -np.tile(data.bd, (n, 1, 1)).ravel()
        k += na + nbd
        vals[k:k + 2 * (n - 1)] = c_df
        vals[k + 2 * (n - 1):k + 2 * (n - 1) + 2 * n] = c_u
        lo = np.full(self.n_rows, -np.inf)
        hi = np.full(self.n_rows, np.inf)
        e = data.xs - data.ad @ data.xs - data.bd @ data.us + data.cd
        beq = np.tile(e, n)
        beq[:NX] += data.ad @ data.x0
        lo[:NX * n] = hi[:NX * n] = beq
        r = self._pg_row
        shift = np.full(n, c_d * data.d + c_0)
        shift[0] += c_df * data.x0[DF]
        lo[r:r + n] = lay.soft_lo[-1] - shift
        hi[r + n:r + 2 * n] = lay.soft_hi[-1] - shift
        _, lo[self._rate_row:self._rate_row + lay.n_blocks], hi[self._rate_row:self._rate_row + lay.n_blocks] = (
            lay.rate_rows(data.u_prev))
        r = self._soft_row
        for k in range(len(SOFT_STATES)):
            lo[r:r + n] = lay.soft_lo[k]
            hi[r + n:r + 2 * n] = lay.soft_hi[k]
            r += 2 * n
        zlo, zhi = lay.bounds()
        lo[self._bound_row:], hi[self._bound_row:] = zlo, zhi
        _, f_in, const = lay.input_cost(data.u_prev)
        q = np.zeros(self.n_z)
        q[W:self.n_x:NX] = -lay.w_omega * data.omega_ref
        q[self.n_x:] = f_in
        const += 0.5 * lay.w_omega * n * data.omega_ref**2
        return vals[self._perm], q, lo, hi, const

    def inputs(self, z: np.ndarray) -> np.ndarray:
        """The condensed variables [U, ε] of a sparse solution."""
        return z[self.n_x:]
