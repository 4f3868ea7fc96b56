"""One MPC step (paper Fig. 5): stationary point from P_pb and the previous P_g*, linearise,
discretise, build and solve the QP, apply the first input projected onto its hard limits.
A failed, infeasible or late solve (or stale inputs) applies the shifted previous plan."""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...models.layout import HYDRAULIC_STATES
from ...models.optimal_speed import optimal_speed
from ...settings.mpc import MpcSettings
from ...settings.plant import SharedSettings
from ...stats import Samples, summary
from ..discretise import METHODS
from .model import G_REF, H_ST, P_REF, MpcModel, W
from .qp import EPS_H_ST, EPS_OMEGA, EPS_P_G, EPS_Q, Layout, StepData, expand
from .solvers import PATHS, SolveResult

log = logging.getLogger("vshp_ros")


@dataclass(frozen=True)
class MpcInputs:
    """Estimates at the start of a step: Δf and dΔf/dt (PLL), the hydraulic state (KF, in the
    order of models/layout.py HYDRAULIC_STATES), ω and P_g (measured), P_pb and H_g,v (power
    balance estimator; h_grid ≤ 0: the configured H_g)."""

    delta_f: float
    rocof: float
    hydraulic: tuple[float, ...]
    omega: float
    p_g: float
    p_pb: float
    h_grid: float

    @classmethod
    def of(cls, estimate: Any = None, **values: float) -> MpcInputs:
        """The inputs with the hydraulic state by name: from `estimate` (a HydraulicEstimate, its
        fields) or as keywords (g=..., q=..., ...), the others as keywords."""
        hydraulic = tuple(getattr(estimate, s) if estimate is not None else values.pop(s)
                          for s in HYDRAULIC_STATES)
        return cls(hydraulic=hydraulic, **values)

    def state(self, name: str) -> float:
        """One hydraulic state by its name."""
        return self.hydraulic[HYDRAULIC_STATES.index(name)]

    def x0(self) -> np.ndarray:
        return np.array([self.delta_f, *self.hydraulic, self.omega])


@dataclass
class MpcOutput:
    p_g_ref: float
    g_ref: float
    status: str
    solver: str
    solve_time_ms: float = 0.0
    step_time_ms: float = 0.0
    iterations: int = 0
    cost: float = float("nan")
    slacks: dict[str, float] = field(default_factory=dict)
    omega_ref: float = float("nan")
    vsg_saturated: bool = False
    predicted_omega: np.ndarray = field(default_factory=lambda: np.zeros(0))
    predicted_h_st: np.ndarray = field(default_factory=lambda: np.zeros(0))
    predicted_g_ref: np.ndarray = field(default_factory=lambda: np.zeros(0))
    predicted_p_g_ref: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def source(self) -> str:
        return "mpc" if self.status.startswith("solved") else "fallback"


class MpcController:
    def __init__(self, shared: SharedSettings, settings: MpcSettings, solver: str | None = None):
        self.shared, self.s = shared, settings
        self.layout = Layout.from_settings(shared, settings)
        self.model = MpcModel(shared, settings.stationary.p_g_min, settings.stationary.p_g_max)
        self.discretise = METHODS[settings.horizon.discretisation]
        self.path = PATHS[solver or settings.solver.name](self.layout, settings.solver)
        #: a solve slower than solver.time_limit_ms is "late" (shifted plan applied). Off where
        #: results must not depend on the machine's load (lockstep and sync clocks; the solvers'
        #: own time limit stays as the guard against a runaway solve).
        self.deadlines = True
        self.u_applied: np.ndarray | None = None
        self.plan: np.ndarray | None = None  # per-step inputs (N × 2)
        self.pred: np.ndarray | None = None  # predicted states (N × 6)
        self.last_data: StepData | None = None
        self.counts: Counter[str] = Counter()
        self.solve_ms = Samples()
        self.step_ms = Samples()
        self.iterations = Samples()
        self._last_log = -1e9

    # -- one step -----------------------------------------------------------------------------
    def linearise(self, inp: MpcInputs, omega_ref: float) -> StepData:
        """Stationary point, analytic Jacobians, discretisation (eqs. (lin), (dis)). The VSG
        counts as saturated for this step when its unclipped command (eq. (5) on the measured
        Δf, dΔf/dt and the applied P_g*) is outside the converter range: the model then holds
        P_g at that limit (the converter clip linearised at the current point)."""
        model, conv = self.model, self.shared.plant.converter
        if inp.h_grid > 0:
            model.h_grid = inp.h_grid
        p_ref = float(self.u_applied[P_REF])
        cmd = model.vsg_command(inp.delta_f, inp.rocof, p_ref)
        model.p_g_saturated = conv.p_max if cmd > conv.p_max else conv.p_min if cmd < conv.p_min else None
        op = model.operating_point(inp.p_pb, p_ref, omega_ref, inp.delta_f)
        a, b = model.jacobians(op.x, op.u, op.d, omega_ref)
        c = model.rhs(op.x, op.u, op.d, omega_ref)
        ad, bd, cd = self.discretise(a, b, c, self.s.horizon.dt_s)
        return StepData(ad=ad, bd=bd, cd=cd, xs=op.x, us=op.u, x0=inp.x0(), d=inp.p_pb, omega_ref=omega_ref,
                        u_prev=self.u_applied.copy(), pg_coef=model.p_g_coefficients())

    def step(self, inp: MpcInputs) -> MpcOutput:
        t0 = time.perf_counter()
        if self.u_applied is None:
            self.u_applied = np.array([self.layout.p_g0, inp.state("g")])
        omega_ref = optimal_speed(inp.p_g, self.shared.plant.optimal_speed)
        try:
            data = self.last_data = self.linearise(inp, omega_ref)
            res = self.path.solve(data)
        except Exception as err:  # never leave the plant without a setpoint
            log.warning("mpc_controller: step failed (%s: %s)", type(err).__name__, err)
            data, res = None, SolveResult(None, "failed", 0, 0.0, 0.0, float("nan"))
        if res.ok and self.deadlines and res.solve_ms > self.s.solver.time_limit_ms:
            res.status = "late"
        self.counts["solves"] += 1
        self.counts["vsg_saturated"] += self.model.p_g_saturated is not None
        self.solve_ms.append(res.solve_ms)
        self.iterations.append(res.iterations)
        if res.ok:
            self.plan = expand(self.layout, res.z)
            self.pred = res.states if res.states is not None else data.simulate(self.layout, res.z)
            out = self._apply(res.status, omega_ref)
            out.slacks = {name: float(res.z[self.layout.n_u + k]) for name, k in
                          (("q", EPS_Q), ("h_st", EPS_H_ST), ("omega", EPS_OMEGA), ("p_g", EPS_P_G))}
            out.cost = res.cost
        else:
            self.counts["failures"] += 1
            self._log_failure(res.status)
            self.counts[res.status] += 1
            out = self.hold(f"fallback_{res.status}", omega_ref)
        out.solver, out.iterations, out.solve_time_ms = self.path.name, res.iterations, res.solve_ms
        out.step_time_ms = (time.perf_counter() - t0) * 1e3
        self.step_ms.append(out.step_time_ms)
        self.counts[out.status] += 1
        return out

    def _log_failure(self, status: str) -> None:
        """At most one log line a second (wall clock), with the count so far."""
        now = time.monotonic()
        if now - self._last_log >= 1.0:
            self._last_log = now
            log.warning("mpc_controller: %s solve, applying the shifted plan (%d failed or late so far)",
                        status, self.counts["failures"])

    def hold(self, status: str, omega_ref: float = float("nan"), steps: int = 1) -> MpcOutput:
        """Apply the previous plan shifted by `steps` MPC steps, the time since it was made (or
        hold the applied inputs when there is none)."""
        if self.plan is not None:
            for _ in range(max(1, steps)):
                self.plan = np.vstack((self.plan[1:], self.plan[-1:]))
                self.pred = np.vstack((self.pred[1:], self.pred[-1:]))
        return self._apply(status, omega_ref)

    def stale_step(self, steps: int = 1) -> MpcOutput:
        """Required inputs are stale: keep the plan shifted by the `steps` elapsed, say so."""
        self.counts["stale"] += 1
        out = self.hold("fallback_stale", steps=steps)
        out.solver = self.path.name
        self.counts[out.status] += 1
        return out

    # -- applying -----------------------------------------------------------------------------
    def project(self, u: np.ndarray) -> np.ndarray:
        """The setpoint within its hard limits: P_g* range, g* range and rate from the applied g*."""
        lay = self.layout
        p = min(lay.p_ref_hi, max(lay.p_ref_lo, float(u[P_REF])))
        g_prev = float(self.u_applied[G_REF])
        lo, hi = max(lay.g_lo, g_prev - lay.dg_max), min(lay.g_hi, g_prev + lay.dg_max)
        if lo > hi:  # applied g* outside its range by more than one step: restore the range first
            lo, hi = lay.g_lo, lay.g_hi
        g = min(hi, max(lo, float(u[G_REF])))
        return np.array([p, g])

    def _apply(self, status: str, omega_ref: float) -> MpcOutput:
        if self.u_applied is None:
            raise RuntimeError("the MPC has no applied input yet (no step with inputs)")
        wanted = self.plan[0] if self.plan is not None else self.u_applied
        self.u_applied = self.project(wanted)
        out = MpcOutput(p_g_ref=float(self.u_applied[P_REF]), g_ref=float(self.u_applied[G_REF]),
                        status=status, solver=self.path.name, omega_ref=omega_ref)
        out.vsg_saturated = self.model.p_g_saturated is not None
        if self.plan is not None:
            out.predicted_omega, out.predicted_h_st = self.pred[:, W].copy(), self.pred[:, H_ST].copy()
            out.predicted_p_g_ref, out.predicted_g_ref = self.plan[:, P_REF].copy(), self.plan[:, G_REF].copy()
        return out

    # -- metrics ------------------------------------------------------------------------------
    def diagnostics(self) -> dict:
        return {
            "solver": self.path.name,
            "counts": dict(self.counts),
            "solves": self.counts["solves"],
            "failures": self.counts["failures"],
            "late": self.counts["late"],
            "stale": self.counts["stale"],
            "solve_ms": summary(self.solve_ms),
            "step_ms": summary(self.step_ms),
            "iterations_max": int(max(self.iterations, default=0)),
        }

