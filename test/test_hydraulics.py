"""The one hydraulic model (models.hydraulics, models.steady_state) and the one discretisation
(control.discretise) that the plant, the Kalman filter and the MPC share."""

from __future__ import annotations

import math

import numpy as np
import pytest
from layout_support import hyd_vector
from scipy.signal import cont2discrete

from vshp_ros.control import kalman_model as km
from vshp_ros.control.discretise import euler, zoh
from vshp_ros.control.mpc import model as mpc_model
from vshp_ros.models import hydraulics as hyd
from vshp_ros.models import plant as plant_model
from vshp_ros.models.optimal_speed import optimal_speed
from vshp_ros.models.steady_state import hydraulic_steady_state

POINTS = [  # (x, u): stationary-like, flow into the tank at a small opening, flow out of it
    (hyd_vector(g=0.76, q=0.78, q_hr=0.78, h_st=0.96), np.array([0.76, 0.985])),
    (hyd_vector(g=0.30, q=0.35, q_hr=0.50, h_st=1.05), np.array([0.25, 1.04])),
    (hyd_vector(g=1.20, q=1.10, q_hr=0.95, h_st=0.85), np.array([1.25, 1.09])),
]


def central(fun, x, eps=1e-6):
    cols = []
    for e in np.eye(len(x)):
        cols.append((np.asarray(fun(x + eps * e)) - np.asarray(fun(x - eps * e))) / (2 * eps))
    return np.array(cols).T


@pytest.mark.parametrize("point", POINTS)
def test_jacobians_match_finite_differences(shared, point):
    x, u = point
    p = shared.plant
    jac = hyd.jacobians(x, u, p)
    checks = {
        "a": (jac.a, central(lambda z: hyd.rates(z, u, p), x)),
        "b": (jac.b, central(lambda v: hyd.rates(x, v, p), u)),
        "dh_dx": (jac.dh_dx, central(lambda z: [hyd.head(z, p)], x)[0]),
        "dpm_dx": (jac.dpm_dx, central(lambda z: [hyd.power(z, u[hyd.OMEGA], p)], x)[0]),
        "dpm_domega": (jac.dpm_domega, central(lambda v: [hyd.power(x, v[0], p)], u[hyd.OMEGA:])[0, 0]),
    }
    for name, (analytic, fd) in checks.items():
        scale = max(1.0, float(np.abs(fd).max()))
        np.testing.assert_allclose(analytic, fd, atol=1e-7 * scale, err_msg=name)
    assert np.count_nonzero(jac.a) >= 8 and np.count_nonzero(jac.dpm_dx) == 2


def test_rk4_step_is_fourth_order():
    """dx/dt = -x + t with t = c h from the stage fraction c: halving h divides the one-step
    error by 32 (local error O(h^5)); a wrong stage time breaks it."""
    def error(h):
        step = hyd.rk4_step(lambda x, c: [-x[0] + c * h], [1.0], h)[0]
        return abs(step - (h - 1.0 + 2.0 * math.exp(-h)))  # x(0) = 1

    ratio = error(0.2) / error(0.1)
    assert 28 < ratio < 36


def test_integrate_holds_the_stationary_point_and_follows_a_step(shared):
    p = shared.plant
    omega = optimal_speed(0.8, p.optimal_speed)
    hp = hydraulic_steady_state(0.8, omega, p)
    x0 = hp.state()
    np.testing.assert_allclose(hyd.integrate(x0, [hp.g, omega], 1.0, 50, p), x0, atol=1e-13)
    coarse = hyd.integrate(x0, [hp.g - 0.05, omega], 1.0, 20, p)
    fine = hyd.integrate(x0, [hp.g - 0.05, omega], 1.0, 200, p)
    assert np.abs(coarse - x0).max() > 0.01  # it moved
    np.testing.assert_allclose(coarse, fine, atol=1e-6)


@pytest.mark.parametrize("p_m, omega", [(0.8, 0.985), (0.3, 0.93), (1.0, 1.09)])
def test_stationary_point_newton_from_a_neighbour_equals_the_bracketing_search(shared, p_m, omega):
    p = shared.plant
    ref = hydraulic_steady_state(p_m, omega, p)
    x = ref.state()
    assert np.abs(hyd.rates(x, [ref.g, omega], p)).max() < 1e-12
    assert hyd.power(x, omega, p) == pytest.approx(p_m, abs=1e-12)
    for start in (ref.q * 0.9, ref.q * 1.05):
        warm = hydraulic_steady_state(p_m, omega, p, q_start=start)
        assert warm.q == pytest.approx(ref.q, abs=1e-12) and warm.g == pytest.approx(ref.g, abs=1e-12)
    # a start past the power maximum falls back to the search instead of the wrong branch
    assert hydraulic_steady_state(p_m, omega, p, q_start=3.0).q == pytest.approx(ref.q, abs=1e-12)


def test_plant_kf_and_mpc_share_the_hydraulic_block(shared):
    """The three layouts put [g, q, q_hr, h_st] where models.hydraulics says, and their rates of
    that block are the shared ones."""
    p = shared.plant
    x_h, u_h = POINTS[1]
    assert (plant_model.G, plant_model.Q, plant_model.Q_HR, plant_model.H_ST) == (hyd.G, hyd.Q, hyd.Q_HR, hyd.H_ST)
    assert km.STATES == hyd.STATES
    # plant: state = the block, then omega, delta_f, angle, the governors
    pm = plant_model.PlantModel(shared)
    x_plant, _ = pm.stationary_state()
    x_plant[:hyd.N_STATES] = x_h
    x_plant[plant_model.OMEGA] = u_h[hyd.OMEGA]
    dx, out = pm.rates(x_plant, 0.8, u_h[hyd.G_REF])
    np.testing.assert_array_equal(dx[:hyd.N_STATES], hyd.rates(x_h, u_h, p))
    assert out.h == hyd.head(x_h, p) and out.p_m == hyd.power(x_h, u_h[hyd.OMEGA], p)
    # MPC: [delta_f, block, omega]
    ctl = mpc_model.MpcModel(shared, 0.05, 1.0)
    x_mpc = np.concatenate(([0.001], x_h, [u_h[hyd.OMEGA]]))
    f = ctl.rhs(x_mpc, np.array([0.8, u_h[hyd.G_REF]]), -0.8, 1.0)
    np.testing.assert_array_equal(f[mpc_model.HYD], hyd.rates(x_h, u_h, p))
    a, b = ctl.jacobians(x_mpc, np.array([0.8, u_h[hyd.G_REF]]), -0.8, 1.0)
    jac = hyd.jacobians(x_h, u_h, p)
    np.testing.assert_array_equal(a[mpc_model.HYD, mpc_model.HYD], jac.a)
    np.testing.assert_array_equal(b[mpc_model.HYD, mpc_model.G_REF], jac.b[:, hyd.G_REF])


def test_zoh_matches_scipy_cont2discrete_with_and_without_the_affine_term(shared):
    x, u = POINTS[1]
    jac = hyd.jacobians(x, u, shared.plant)
    a, b = jac.a, jac.b
    n = len(x)
    c = hyd_vector(g=1e-3, q=-2e-3, q_hr=3e-3, h_st=5e-4)
    ad, bd, cd = zoh(a, b, None, 0.2)
    assert cd is None
    ref_a, ref_b, *_ = cont2discrete((a, b, np.eye(n), np.zeros((n, 2))), 0.2, method="zoh")
    np.testing.assert_allclose(ad, ref_a, atol=1e-14)
    np.testing.assert_allclose(bd, ref_b, atol=1e-14)
    # the affine term is one more input held at 1
    ad2, bd2, cd2 = zoh(a, b, c, 0.2)
    _, ref_bc, *_ = cont2discrete((a, np.column_stack((b, c)), np.eye(n), np.zeros((n, 3))), 0.2, method="zoh")
    np.testing.assert_allclose(ad2, ref_a, atol=1e-14)
    np.testing.assert_allclose(bd2, ref_bc[:, :2], atol=1e-14)
    np.testing.assert_allclose(cd2, ref_bc[:, 2], atol=1e-14)
    ae, be, ce = euler(a, b, c, 0.2)
    np.testing.assert_allclose(ae, np.eye(n) + 0.2 * a)
    np.testing.assert_allclose(ce, 0.2 * c)
    assert euler(a, b, None, 0.2)[2] is None and np.allclose(be, 0.2 * b)
