"""The QP: both solver paths meet every hard constraint and agree with each other and with an
independent dense solver; the condensed and sparse objectives are the same function."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from layout_support import hyd_vector

from vshp_ros.control.mpc.condensed import CondensedQp
from vshp_ros.control.mpc.controller import MpcController, MpcInputs
from vshp_ros.control.mpc.qp import violations
from vshp_ros.control.mpc.solvers import DaqpPath, OsqpPath
from vshp_ros.control.mpc.sparse import SparseQp
from vshp_ros.settings.mpc import MpcSettings

CASES = {
    # name: (delta_f, rocof, g, q, q_hr, h_st, omega, p_g, p_pb, applied P_g*, applied g*)
    "load_drop": (0.002, 0.002, 0.60, 0.66, 0.74, 0.962, 1.01, 0.55, -0.45, 0.8, 0.60),
    "rate_limited": (0.0, 0.0, 0.76, 0.78, 0.78, 0.958, 1.20, 0.8, -0.8, 0.8, 0.76),
    "h_st_high": (0.003, 0.0, 0.28, 0.29, 0.45, 1.09, 0.97, 0.45, -0.45, 0.8, 0.28),
    "unit_loss": (-0.02, -0.005, 1.0, 0.95, 0.93, 0.93, 0.93, 1.0, -1.6, 0.8, 1.0),
    "load_loss": (0.006, 0.0, 0.2, 0.21, 0.25, 1.0, 1.0, 0.05, 0.3, 0.8, 0.2),
}


@pytest.fixture(scope="module")
def settings(cfg):
    """The configured MPC with a generous solver time limit: a cold OSQP start on the hardest
    case needs ~1e4 iterations, and tests must not depend on the machine's speed."""
    s = cfg.node("mpc_controller", MpcSettings)
    return dataclasses.replace(s, solver=dataclasses.replace(s.solver, time_limit_ms=60_000.0))


def step_data(shared, settings, case):
    df, rocof, g, q, q_hr, h_st, w, p_g, p_pb, p_ref, g_ref = case
    ctl = MpcController(shared, settings)
    ctl.u_applied = np.array([p_ref, g_ref])
    inp = MpcInputs(delta_f=df, rocof=rocof, hydraulic=tuple(hyd_vector(g=g, q=q, q_hr=q_hr, h_st=h_st)), omega=w,
                    p_g=p_g, p_pb=p_pb, h_grid=shared.h_grid_v)
    return ctl, ctl.linearise(inp, 0.95 if p_g < 0.8 else 1.05)


def quadprog_solve(qp):
    """The same dense QP through quadprog (Goldfarb-Idnani), as an independent reference."""
    quadprog = pytest.importorskip("quadprog")
    n = len(qp.f)
    rows, rhs = [], []
    for a, lo, hi in ((np.eye(n), qp.zlo, qp.zhi), (qp.a, qp.lo, qp.hi)):
        fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
        rows += [a[fin_lo], -a[fin_hi]]
        rhs += [lo[fin_lo], -hi[fin_hi]]
    c, b = np.vstack(rows), np.concatenate(rhs)
    return quadprog.solve_qp(qp.h, -qp.f, c.T, b, 0)[0]


@pytest.mark.parametrize("name", sorted(CASES))
def test_both_paths_meet_hard_constraints_and_agree(shared, settings, name):
    ctl, data = step_data(shared, settings, CASES[name])
    lay = ctl.layout
    res_d = DaqpPath(lay, settings.solver).solve(data)
    res_o = OsqpPath(lay, settings.solver).solve(data)
    assert res_d.status == "solved" and res_o.ok, (res_d.status, res_o.status)
    for res, tol in ((res_d, 1e-9), (res_o, 1e-5)):
        v = violations(lay, data, res.z)
        assert max(v.values()) <= tol, v
    qp = CondensedQp(lay).build(data)
    assert qp.max_violation(res_d.z) <= 1e-8
    z_ref = quadprog_solve(qp)
    nu = lay.n_u
    assert np.abs(res_d.z[:nu] - z_ref[:nu]).max() < 1e-6
    assert np.abs(res_o.z[:nu] - res_d.z[:nu]).max() < 2e-3
    assert res_o.cost == pytest.approx(res_d.cost, rel=1e-4, abs=1e-6)
    assert res_d.cost == pytest.approx(qp.objective(z_ref), rel=1e-9, abs=1e-9)


def test_rate_limit_binds_at_every_block_boundary(shared, settings):
    """ω far above ω*: the guide vane closes at 0.04 per boundary, from the applied g* on."""
    ctl, data = step_data(shared, settings, CASES["rate_limited"])
    z = DaqpPath(ctl.layout, settings.solver).solve(data).z
    g = np.concatenate(([data.u_prev[1]], z[1:ctl.layout.n_u:2]))
    steps = np.diff(g)
    assert steps[0] == pytest.approx(-settings.limits.delta_g_ref_max, abs=1e-9)
    assert np.all(np.abs(steps) <= settings.limits.delta_g_ref_max + 1e-9)
    assert np.sum(np.isclose(steps, -settings.limits.delta_g_ref_max, atol=1e-9)) >= 4


def test_soft_h_st_limit_is_used_before_violating(shared, settings):
    """h_st near 1.1: the q/h_st/ω slacks stay small and non-negative."""
    ctl, data = step_data(shared, settings, CASES["h_st_high"])
    z = DaqpPath(ctl.layout, settings.solver).solve(data).z
    eps = z[ctl.layout.n_u:]
    assert np.all(eps >= -1e-12)
    assert eps[1] < 0.02  # h_st slack: S = 1e6 keeps it tiny
    h_st = data.simulate(ctl.layout, z)[:, 4]
    assert h_st.max() <= settings.slack.h_st_max + eps[1] + 1e-9


def test_condensed_and_sparse_objectives_are_equal(shared, settings):
    ctl, data = step_data(shared, settings, CASES["load_drop"])
    lay = ctl.layout
    z = DaqpPath(lay, settings.solver).solve(data).z
    z = z + np.concatenate((np.linspace(-0.01, 0.01, lay.n_u), np.full(4, 0.01)))  # not only at the optimum
    dense = CondensedQp(lay).build(data).objective(z)
    sq = SparseQp(lay)
    p, _ = sq.pattern()
    _, q, _, _, const = sq.values(data)
    full = np.concatenate((data.simulate(lay, z).ravel(), z))
    p_full = p + sp.triu(p, k=1).T
    assert dense == pytest.approx(0.5 * full @ (p_full @ full) + q @ full + const, rel=1e-12)


def test_osqp_is_set_up_once_and_updated(shared, settings):
    ctl, data = step_data(shared, settings, CASES["load_drop"])
    path = OsqpPath(ctl.layout, settings.solver)
    path.solve(data)
    solver = path.solver
    _, data2 = step_data(shared, settings, CASES["rate_limited"])
    res = path.solve(data2)
    assert path.solver is solver and res.ok
    ref = DaqpPath(ctl.layout, settings.solver).solve(data2)
    assert np.abs(res.z[:ctl.layout.n_u] - ref.z[:ctl.layout.n_u]).max() < 2e-3
