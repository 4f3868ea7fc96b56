"""One MPC step: steady state, fallback to the shifted plan, projection onto the hard limits,
the no-stationary-point case and a saturated VSG."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vshp_ros.control.mpc.controller import MpcController, MpcInputs
from vshp_ros.control.mpc.solvers import SolveResult
from vshp_ros.models.optimal_speed import optimal_speed
from vshp_ros.models.steady_state import hydraulic_steady_state
from vshp_ros.settings.base import SettingsError, build
from vshp_ros.settings.mpc import MpcSettings


@pytest.fixture(scope="module")
def settings(cfg):
    """The configured MPC with a generous solver time limit (a cold OSQP start on the no-
    stationary-point case needs ~1e4 iterations; tests must not depend on the machine's speed)."""
    s = cfg.node("mpc_controller", MpcSettings)
    return dataclasses.replace(s, solver=dataclasses.replace(s.solver, time_limit_ms=60_000.0))


@pytest.fixture(params=["daqp", "osqp"])
def ctl(request, shared, settings):
    return MpcController(shared, settings, request.param)


def stationary_inputs(shared, p_g=0.8, **changes):
    w = optimal_speed(p_g, shared.plant.optimal_speed)
    hp = hydraulic_steady_state(p_g, w, shared.plant)
    inp = MpcInputs.of(hp, delta_f=0.0, rocof=0.0, omega=w, p_g=p_g, p_pb=-p_g, h_grid=shared.h_grid_v)
    return dataclasses.replace(inp, **changes)


def load_drop_inputs(shared, k):
    """A crude load-drop transient for step k (not a simulation: inputs that move)."""
    return stationary_inputs(shared, delta_f=0.001 * k, p_g=0.8 - 0.05 * k, p_pb=-0.8 + 0.05 * k,
                             omega=0.985 + 0.005 * k)


def assert_within_hard_limits(out, prev_g, settings):
    lim = settings.limits
    assert lim.g_ref_min <= out.g_ref <= lim.g_ref_max
    assert abs(out.g_ref - prev_g) <= lim.delta_g_ref_max + 1e-12
    assert lim.p_g_ref_min <= out.p_g_ref <= lim.p_g_ref_max


def test_steady_state_holds_the_operating_point(ctl, shared):
    inp = stationary_inputs(shared)
    for _ in range(3):
        out = ctl.step(inp)
        assert out.status == "solved" and out.source == "mpc"
        assert out.p_g_ref == pytest.approx(shared.plant.rating.p_g0, abs=1e-5)
        assert out.g_ref == pytest.approx(inp.state("g"), abs=1e-5)
    assert out.omega_ref == pytest.approx(0.985)
    assert out.predicted_omega.shape == (41,) and np.allclose(out.predicted_omega, 0.985, atol=1e-5)
    assert max(out.slacks.values()) < 1e-6


def test_transient_respects_hard_limits(ctl, shared, settings):
    prev = stationary_inputs(shared).state("g")
    for k in range(8):
        out = ctl.step(load_drop_inputs(shared, k))
        assert out.status.startswith("solved")
        assert_within_hard_limits(out, prev, settings)
        prev = out.g_ref
    assert prev < stationary_inputs(shared).state("g") - 0.1  # the vane closes after the load drop


@pytest.mark.parametrize("status", ["failed", "infeasible", "late"])
def test_failed_solve_applies_the_shifted_plan(ctl, shared, settings, monkeypatch, status):
    for k in range(4):
        out = ctl.step(load_drop_inputs(shared, k))
    plan = ctl.plan.copy()
    ms = settings.solver.time_limit_ms * 2 if status == "late" else 0.1
    fake = SolveResult(np.zeros(ctl.layout.n_u + 4) if status == "late" else None,
                       "solved" if status == "late" else status, 5, ms, 0.1, 0.0)
    monkeypatch.setattr(ctl.path, "solve", lambda data: fake)
    prev = out.g_ref
    for i in (1, 2):
        out = ctl.step(load_drop_inputs(shared, 4 + i))
        assert out.status == f"fallback_{status}" and out.source == "fallback"
        assert out.p_g_ref == pytest.approx(plan[i, 0]) and out.g_ref == pytest.approx(plan[i, 1])
        assert_within_hard_limits(out, prev, settings)
        prev = out.g_ref
    assert ctl.counts["failures"] == 2 and ctl.counts[status] == 2


def test_exception_in_the_solver_falls_back(ctl, shared, monkeypatch):
    ctl.step(stationary_inputs(shared))

    def broken(data):
        raise ValueError("injected")

    monkeypatch.setattr(ctl.path, "solve", broken)
    out = ctl.step(stationary_inputs(shared))
    assert out.status == "fallback_failed" and np.isfinite([out.p_g_ref, out.g_ref]).all()


def test_stale_step_keeps_shifted_plan(ctl, shared):
    ctl.step(load_drop_inputs(shared, 3))
    plan = ctl.plan.copy()
    out = ctl.stale_step()
    assert out.status == "fallback_stale" and out.g_ref == pytest.approx(plan[1, 1])
    assert ctl.counts["stale"] == 1


def test_projection_onto_hard_limits(shared, settings):
    ctl = MpcController(shared, settings)
    ctl.u_applied = np.array([0.8, 0.5])
    lim = settings.limits
    assert ctl.project(np.array([1.7, 0.9])) == pytest.approx([lim.p_g_ref_max, 0.5 + lim.delta_g_ref_max])
    assert ctl.project(np.array([-0.3, 0.0])) == pytest.approx([lim.p_g_ref_min, 0.5 - lim.delta_g_ref_max])
    ctl.u_applied = np.array([0.8, lim.g_ref_min + 0.01])
    assert ctl.project(np.array([0.8, 0.0]))[1] == pytest.approx(lim.g_ref_min)


@pytest.mark.parametrize("p_pb", [-1.8, 0.3])
def test_no_stationary_point_gives_finite_feasible_result(ctl, shared, settings, p_pb):
    """−P_pb outside [0, 1] (a large unit loss, a large load loss)."""
    inp = stationary_inputs(shared, p_pb=p_pb, delta_f=-0.002 if p_pb < 0 else 0.002)
    prev = inp.state("g")
    for _ in range(3):
        out = ctl.step(inp)
        assert out.status == "solved", out.status
        assert np.all(np.isfinite(out.predicted_omega)) and np.isfinite(out.cost)
        assert_within_hard_limits(out, prev, settings)
        prev = out.g_ref


def test_saturated_vsg_does_not_wind_down_p_g_ref(shared, settings):
    """Unit loss: the VSG asks for far more than the converter gives. The MPC opens the vane
    and leaves P_g* near its reference instead of driving it to 0 (docs/architecture.md §9)."""
    ctl = MpcController(shared, settings)
    inp = dataclasses.replace(stationary_inputs(shared), delta_f=-0.02, rocof=-0.01, p_g=1.0, p_pb=-1.6)
    out = ctl.step(inp)
    assert ctl.model.p_g_saturated == shared.plant.converter.p_max
    assert out.p_g_ref > 0.75
    assert out.g_ref == pytest.approx(inp.state("g") + settings.limits.delta_g_ref_max)
    assert ctl.counts["vsg_saturated"] == 1


def test_settings_are_validated(cfg):
    raw = dict(cfg.sections["mpc_controller"])
    raw["horizon"] = dict(raw["horizon"], blocks=[1, 2, 3])
    with pytest.raises(SettingsError, match="blocks"):
        build(MpcSettings, raw, "mpc_controller")
    raw = dict(cfg.sections["mpc_controller"], period_s=0.1)
    with pytest.raises(SettingsError, match="dt_s"):
        build(MpcSettings, raw, "mpc_controller")
    raw = dict(cfg.sections["mpc_controller"])
    raw["slack"] = dict(raw["slack"], omega_min=2.5)
    with pytest.raises(SettingsError, match="omega_min"):
        build(MpcSettings, raw, "mpc_controller")


def test_vsg_saturated_at_zero_power(shared, settings):
    """A load loss larger than the plant: the VSG asks for negative power, the converter gives 0;
    the linearisation point is clipped (P_m > 0) and the vane closes at its rate limit."""
    ctl = MpcController(shared, settings)
    inp = dataclasses.replace(stationary_inputs(shared), delta_f=0.012, rocof=0.002, p_g=0.0, p_pb=0.6)
    out = ctl.step(inp)
    assert ctl.model.p_g_saturated == shared.plant.converter.p_min
    assert out.status == "solved"
    assert out.g_ref == pytest.approx(inp.state("g") - settings.limits.delta_g_ref_max)
