"""The two QP paths: condensed + DAQP (warm-started active set) and sparse + OSQP (set up once,
updated every step, warm-started, with a time limit). Both return [U, ε]."""

from __future__ import annotations

import time
from dataclasses import dataclass

import daqp
import numpy as np
import osqp

from ...settings.mpc import SolverSettings
from .condensed import CondensedQp, DenseQp
from .qp import Layout, StepData
from .sparse import SparseQp


@dataclass
class SolveResult:
    """`status`: solved | solved_inaccurate | infeasible | failed | late. `states`: the predicted
    x_1..x_N (N × 6) when the path has them from building the QP, else None."""

    z: np.ndarray | None
    status: str
    iterations: int
    solve_ms: float
    build_ms: float
    cost: float
    states: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status in ("solved", "solved_inaccurate") and self.z is not None


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


# DAQP exit flags (< 0) -> our status: -1 primal infeasible, -7 time limit
_DAQP_STATUS = {-1: "infeasible", -7: "late"}


class DaqpPath:
    """Condensed QP solved by DAQP through one reused workspace (daqp.Model); with warm start
    the active set of the previous step is kept."""

    name = "daqp"

    def __init__(self, layout: Layout, settings: SolverSettings):
        self.qp = CondensedQp(layout)
        self.s = settings
        self.model: daqp.Model | None = None
        self.last: DenseQp | None = None

    def _settings(self) -> dict:
        d = self.s.daqp
        return dict(primal_tol=d.primal_tol, dual_tol=d.dual_tol, iter_limit=d.iter_limit,
                    time_limit=self.s.time_limit_ms * 1e-3)

    def solve(self, data: StepData) -> SolveResult:
        t0 = time.perf_counter()
        qp = self.last = self.qp.build(data)
        bu = np.concatenate((qp.zhi, qp.hi))
        bl = np.concatenate((qp.zlo, qp.lo))
        build_ms = _ms(t0)
        t0 = time.perf_counter()
        sense = np.zeros(len(bu), dtype=np.int32)
        if self.model is None:
            self.model = daqp.Model()
            self.model.settings = self._settings()
            flag, _ = self.model.setup(qp.h, qp.f, qp.a, bu, bl, sense)
        elif self.s.daqp.warm_start:
            flag = self.model.update(H=qp.h, f=qp.f, A=qp.a, bupper=bu, blower=bl)
        else:
            flag = self.model.update(H=qp.h, f=qp.f, A=qp.a, bupper=bu, blower=bl, sense=sense)
        if flag < 0:
            self.model = None
            return SolveResult(None, "failed", 0, _ms(t0), build_ms, float("nan"))
        z, _, exitflag, info = self.model.solve()
        solve_ms = _ms(t0)
        if exitflag < 0:
            self.model = None  # start the next step from a fresh workspace
            status = _DAQP_STATUS.get(exitflag, "failed")
            return SolveResult(None, status, int(info["iterations"]), solve_ms, build_ms, float("nan"))
        z = np.array(z)
        return SolveResult(z, "solved", int(info["iterations"]), solve_ms, build_ms, qp.objective(z), qp.states(z))


# OSQP status_val (osqp.SolverStatus) -> our status
_OSQP_STATUS = {1: "solved", 2: "solved_inaccurate", 3: "infeasible", 4: "infeasible", 8: "late"}


class OsqpPath:
    """Sparse QP solved by OSQP: set up on the first step, then `update` of A's values, q, l
    and u; OSQP warm-starts from its previous solution."""

    name = "osqp"

    def __init__(self, layout: Layout, settings: SolverSettings):
        self.qp = SparseQp(layout)
        self.s = settings
        self.solver: osqp.OSQP | None = None
        self.const = 0.0

    def _setup(self, ax: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        o = self.s.osqp
        p, a = self.qp.pattern()
        a.data = ax
        self.solver = osqp.OSQP()
        self.solver.setup(p, q, a, lo, hi, verbose=False, eps_abs=o.eps_abs, eps_rel=o.eps_rel,
                          max_iter=o.max_iter, polishing=o.polishing, adaptive_rho=o.adaptive_rho,
                          scaling=o.scaling, warm_starting=o.warm_start,
                          time_limit=self.s.time_limit_ms * 1e-3)

    def solve(self, data: StepData) -> SolveResult:
        t0 = time.perf_counter()
        ax, q, lo, hi, const = self.qp.values(data)
        build_ms = _ms(t0)
        t0 = time.perf_counter()
        if self.solver is None:
            self._setup(ax, q, lo, hi)
        else:
            self.solver.update(Ax=ax, q=q, l=lo, u=hi)
        res = self.solver.solve(raise_error=False)
        solve_ms = _ms(t0)
        status = _OSQP_STATUS.get(int(res.info.status_val), "failed")
        if status not in ("solved", "solved_inaccurate") or res.x is None or not np.all(np.isfinite(res.x)):
            return SolveResult(None, "failed" if status.startswith("solved") else status,
                               int(res.info.iter), solve_ms, build_ms, float("nan"))
        z = np.array(self.qp.inputs(res.x))
        return SolveResult(z, status, int(res.info.iter), solve_ms, build_ms, float(res.info.obj_val) + const)


PATHS = {"daqp": DaqpPath, "osqp": OsqpPath}
