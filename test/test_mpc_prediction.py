"""The MPC's linear prediction from a perturbed point tracks the nonlinear model (and the plant)
over 2 s; the condensed and sparse forms predict the same trajectory."""

from __future__ import annotations

import numpy as np
import pytest
from layout_support import mpc_x

from vshp_ros.control.mpc.condensed import CondensedQp, input_powers
from vshp_ros.control.mpc.controller import MpcController, MpcInputs
from vshp_ros.control.mpc.model import DF, HYD, NX, Q_HR, G, Q, W
from vshp_ros.control.mpc.qp import expand
from vshp_ros.control.mpc.sparse import SparseQp
from vshp_ros.models import plant as pm
from vshp_ros.models.plant import PlantModel
from vshp_ros.settings.mpc import MpcSettings

STEPS = 10  # 2 s at 0.2 s


@pytest.fixture(scope="module")
def settings(cfg):
    return cfg.node("mpc_controller", MpcSettings)


def perturbed_case(shared, settings):
    """A point after a load drop: states off the stationary point of P_pb = −0.6, and an input
    plan that closes the guide vane at the rate limit while raising P_g* a little."""
    ctl = MpcController(shared, settings)
    x0 = mpc_x(0.0015, 1.0, g=0.72, q=0.75, q_hr=0.78, h_st=0.965)
    inp = MpcInputs(delta_f=x0[DF], rocof=0.0, hydraulic=tuple(x0[HYD]), omega=x0[W], p_g=0.65, p_pb=-0.6,
                    h_grid=shared.h_grid_v)
    ctl.u_applied = np.array([0.8, 0.72])
    data = ctl.linearise(inp, 0.95)
    nb = ctl.layout.n_blocks
    z = np.zeros(ctl.layout.n_u + 4)
    z[0:2 * nb:2] = 0.82
    z[1:2 * nb:2] = np.maximum(0.72 - 0.04 * np.arange(1, nb + 1), 0.4)
    return ctl, data, z


def rk4(f, x, h):
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_linear_prediction_tracks_nonlinear_model(shared, settings):
    """Tolerance over 2 s (the states move 0.15-0.2 pu in g, q, q_hr and 0.07 in ω from the
    linearisation point): Δf 1e-6 and g 1e-9 (linear there), q 1.5e-2, q_hr 5e-3, h_st 5e-4,
    ω 2e-3, and below 10 % of the excursion in q, q_hr and ω."""
    ctl, data, z = perturbed_case(shared, settings)
    lin = data.simulate(ctl.layout, z)[:STEPS]
    u = expand(ctl.layout, z)
    x, sub = data.x0.copy(), 100
    ref = []
    for t in range(STEPS):
        x = x.copy()
        for _ in range(sub):
            x = rk4(lambda s, ut=u[t]: ctl.model.rhs(s, ut, data.d, data.omega_ref), x, 0.2 / sub)
        ref.append(x)
    ref = np.array(ref)
    err = np.abs(lin - ref).max(axis=0)
    assert np.all(err < [1e-6, 1e-9, 1.5e-2, 5e-3, 5e-4, 2e-3]), err
    excursion = np.abs(ref - data.xs).max(axis=0)
    assert excursion[G] > 0.1 and excursion[W] > 0.05  # a real transient, not a stationary run
    assert np.all(err[[Q, Q_HR, W]] < 0.1 * excursion[[Q, Q_HR, W]])


def test_linear_prediction_tracks_plant(shared, settings):
    """Against the full plant (converter lag, COI grid with governors, VSG law inline), with
    P_pb the plant's true power balance at the start and then held, as the MPC assumes.
    Tolerance over 2 s: Δf 1e-3 (the other units' governors move the true P_pb, which the
    MPC holds), g 1e-3, q 1.5e-2, q_hr 5e-3, h_st 5e-4, ω 1e-2 (the droop turns the Δf error
    of ~4e-4 into ~0.04 pu of P_g)."""
    ctl, data, z = perturbed_case(shared, settings)
    plant = PlantModel(shared)
    xp, p_g = plant.stationary_state()
    n_hyd = len(data.x0[HYD])  # the plant's state begins with the hydraulic block, as the MPC's after Δf
    xp[:n_hyd], xp[pm.OMEGA], xp[pm.DELTA_F] = data.x0[HYD].tolist(), data.x0[W], data.x0[DF]
    plant.network.add_load(-80.0)
    u = expand(ctl.layout, z)
    p_g = ctl.model.p_g(data.x0[DF], u[0, 0], data.d)
    _, out = plant.rates(xp, p_g, u[0, 1])
    h = shared.h_grid_v
    data.d = 2 * h * out.rocof - p_g  # the true P_pb at t = 0 (D_m = 0)
    lin = data.simulate(ctl.layout, z)[:STEPS]
    got = []
    for t in range(STEPS):
        for _ in range(20):
            _, out = plant.rates(xp, p_g, u[t, 1])
            cmd = u[t, 0] - shared.vsg.k_p * xp[pm.DELTA_F] - shared.vsg.k_d_s * out.rocof
            xp, p_g = plant.advance(xp, p_g, u[t, 1], cmd, 0.01, 2)
        got.append([xp[pm.DELTA_F], *xp[:n_hyd], xp[pm.OMEGA]])
    err = np.abs(lin - np.array(got)).max(axis=0)
    assert np.all(err < [1e-3, 1e-3, 1.5e-2, 5e-3, 5e-4, 1e-2]), err


def test_condensed_and_sparse_forms_predict_the_same(shared, settings):
    ctl, data, z = perturbed_case(shared, settings)
    x = data.simulate(ctl.layout, z)
    c, gam = CondensedQp(ctl.layout).prediction(data)
    np.testing.assert_allclose(c + gam @ z[:ctl.layout.n_u], x, atol=1e-12)
    sq = SparseQp(ctl.layout)
    _, a = sq.pattern()
    a.data, _, lo, hi, _ = sq.values(data)
    full = np.concatenate((x.ravel(), z))
    n_eq = NX * ctl.layout.n_steps
    np.testing.assert_allclose((a @ full)[:n_eq], lo[:n_eq], atol=1e-12)
    np.testing.assert_array_equal(lo[:n_eq], hi[:n_eq])


def test_built_qp_carries_the_predicted_states(shared, settings):
    """The states the DAQP path reports (c + Γ U of the built QP) are the step-by-step linear
    model's, and the doubling powers are A_d^m M."""
    ctl, data, z = perturbed_case(shared, settings)
    qp = CondensedQp(ctl.layout).build(data)
    np.testing.assert_allclose(qp.states(z), data.simulate(ctl.layout, z), atol=1e-12)
    m = np.column_stack((data.bd, data.cd))
    p = input_powers(data.ad, m, 13)
    assert p.shape == (14, NX, 3)
    for k in (0, 1, 2, 7, 13):
        np.testing.assert_allclose(p[k], np.linalg.matrix_power(data.ad, k) @ m, atol=1e-14)
