"""MPC model: analytic Jacobians against finite differences, the stationary point, the VSG/grid
algebraic loop, saturation and the discretisation."""

from __future__ import annotations

import numpy as np
import pytest
from layout_support import mpc_x

from vshp_ros.control.discretise import euler, zoh
from vshp_ros.control.mpc.model import DF, HYD, NX, MpcModel
from vshp_ros.models.grid import frequency_rate
from vshp_ros.models.steady_state import hydraulic_steady_state
from vshp_ros.settings.mpc import MpcSettings


@pytest.fixture(scope="module")
def mpc_settings(cfg):
    return cfg.node("mpc_controller", MpcSettings)


@pytest.fixture
def model(shared, mpc_settings):
    st = mpc_settings.stationary
    return MpcModel(shared, st.p_g_min, st.p_g_max)


def fd_jacobians(model, x, u, d, w_ref, eps=1e-7):
    a = np.column_stack([(model.rhs(x + eps * e, u, d, w_ref) - model.rhs(x - eps * e, u, d, w_ref)) / (2 * eps)
                         for e in np.eye(NX)])
    b = np.column_stack([(model.rhs(x, u + eps * e, d, w_ref) - model.rhs(x, u - eps * e, d, w_ref)) / (2 * eps)
                         for e in np.eye(2)])
    return a, b


POINTS = [  # (x, u, P_pb, omega*) away from any stationary point; q_hr > q and q_hr < q
    (mpc_x(0.002, 1.02, g=0.70, q=0.74, q_hr=0.80, h_st=0.99), np.array([0.75, 0.68]), -0.55, 0.95),
    (mpc_x(-0.004, 0.91, g=0.35, q=0.40, q_hr=0.31, h_st=1.08), np.array([0.90, 0.39]), -0.95, 1.03),
    (mpc_x(0.0, 1.10, g=1.20, q=1.10, q_hr=1.15, h_st=0.85), np.array([0.20, 1.25]), -1.40, 1.09),
]


@pytest.mark.parametrize("saturated", [None, 1.0])
@pytest.mark.parametrize("point", POINTS)
def test_jacobians_match_finite_differences(model, shared, point, saturated):
    """Every entry of A = ∂f/∂x and B = ∂f/∂u, with the generator damping switched on."""
    x, u, d, w_ref = point
    model.p_g_saturated = saturated
    a, b = model.jacobians(x, u, d, w_ref)
    a_fd, b_fd = fd_jacobians(model, x, u, d, w_ref)
    np.testing.assert_allclose(a, a_fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(b, b_fd, rtol=1e-6, atol=1e-7)
    assert np.count_nonzero(a) >= 14  # not trivially zero


def test_jacobian_with_generator_damping(shared, mpc_settings):
    import dataclasses

    gen = dataclasses.replace(shared.plant.generator, d=2.0)
    plant = dataclasses.replace(shared.plant, generator=gen)
    model = MpcModel(dataclasses.replace(shared, plant=plant), 0.05, 1.0)
    x, u, d, w_ref = POINTS[0]
    a, _ = model.jacobians(x, u, d, w_ref)
    a_fd, _ = fd_jacobians(model, x, u, d, w_ref)
    np.testing.assert_allclose(a, a_fd, rtol=1e-6, atol=1e-7)


def test_vsg_grid_loop_is_solved(model, shared):
    """dΔf/dt from the solved k_d loop satisfies the grid equation with the VSG law (5)."""
    df, p_ref, p_pb = 0.003, 0.8, -0.5
    rocof = model.rocof(df, p_ref, p_pb)
    p_g = p_ref - shared.vsg.k_p * df - shared.vsg.k_d_s * rocof
    assert model.p_g(df, p_ref, p_pb) == pytest.approx(p_g, abs=1e-14)
    expected = frequency_rate(shared.h_grid_v, 0.0, p_g + p_pb, 0.0, df, shared.tso.d_m)
    assert rocof == pytest.approx(expected, abs=1e-14)
    # sign convention Δf = f − f*: more VSHP power raises the frequency, the droop brakes it
    assert model.rocof(0.0, 0.9, -0.8) > 0 > model.rocof(0.001, 0.8, -0.8)


def test_stationary_point(model, shared):
    """Inside [0, 1]: ẋ = 0 with g* = g, P_g,s = −P_pb, and the hydraulics of models.steady_state."""
    for p_pb, p_ref, w in ((-0.8, 0.8, 0.985), (-0.4, 0.8, 0.91), (-0.95, 0.7, 1.06)):
        op = model.operating_point(p_pb, p_ref, w, delta_f=0.0)
        assert not op.clipped
        assert op.p_g == pytest.approx(-p_pb, abs=1e-12)
        np.testing.assert_allclose(model.rhs(op.x, op.u, op.d, w), 0.0, atol=1e-11)
        hp = hydraulic_steady_state(-p_pb, w, shared.plant)
        np.testing.assert_allclose(op.x[HYD], hp.state(), atol=1e-10)
    # the default operating point is the plant's initial state (docs/architecture.md §8)
    op = model.operating_point(-0.8, 0.8, 0.985, 0.0)
    np.testing.assert_allclose(op.x, mpc_x(0.0, 0.985, g=0.7597, q=0.7767, q_hr=0.7767, h_st=0.9578), atol=1e-3)


@pytest.mark.parametrize("p_pb", [-1.8, 0.3])
def test_no_stationary_point_keeps_affine_term(model, p_pb):
    """−P_pb outside [0, 1]: the point is clipped, stationary in the hydraulics and the rotor,
    and only the grid row keeps f(x_s, u_s) ≠ 0 (with the sign of the power imbalance)."""
    op = model.operating_point(p_pb, 0.8, 1.0, 0.0)
    assert op.clipped
    assert op.p_g == pytest.approx(model.p_g_max if p_pb < -1 else model.p_g_min)
    assert model.p_g(op.x[DF], op.u[0], op.d) == pytest.approx(op.p_g, abs=1e-12)
    f = model.rhs(op.x, op.u, op.d, 1.0)
    np.testing.assert_allclose(f[1:], 0.0, atol=1e-11)
    assert np.sign(f[DF]) == np.sign(op.p_g + p_pb) != 0


def test_saturated_vsg_gives_constant_power(model, shared):
    model.p_g_saturated = shared.plant.converter.p_max
    assert model.p_g(-0.03, 0.3, -1.5) == shared.plant.converter.p_max
    _, b = model.jacobians(*POINTS[0])
    assert np.all(b[:, 0] == 0)  # P_g* has no effect while the converter is clipped
    op = model.operating_point(-1.5, 0.8, 1.09, delta_f=-0.02)
    assert op.clipped and op.p_g == shared.plant.converter.p_max and op.x[DF] == -0.02


def test_zoh_exact_for_affine_system_and_euler_first_order(model):
    x, u, d, w_ref = POINTS[0]
    a, b = model.jacobians(x, u, d, w_ref)
    c = np.arange(1.0, NX + 1.0) * 1e-3
    ad, bd, cd = zoh(a, b, c, 0.2)
    # integrate ẋ = A x + B u + c finely from x0 with u held
    x0, uu = np.linspace(-0.01, 0.01, NX), np.array([0.02, -0.01])
    xs, n = x0.copy(), 2000
    h = 0.2 / n
    for _ in range(n):
        k1 = a @ xs + b @ uu + c
        k2 = a @ (xs + h / 2 * k1) + b @ uu + c
        k3 = a @ (xs + h / 2 * k2) + b @ uu + c
        k4 = a @ (xs + h * k3) + b @ uu + c
        xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(ad @ x0 + bd @ uu + cd, xs, atol=1e-12)
    ae, be, _ = euler(a, b, c, 0.2)
    np.testing.assert_allclose(ae, np.eye(NX) + 0.2 * a)
    np.testing.assert_allclose(be, 0.2 * b)
    # Euler is first order: halving the step quarters its one-step error
    err = [np.abs(euler(a, b, c, h)[0] - zoh(a, b, c, h)[0]).max() for h in (0.02, 0.01)]
    assert 3.5 < err[0] / err[1] < 4.5
