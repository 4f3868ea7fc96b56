"""Kalman filter of the hydraulic states: its linear model, discretisation, convergence on the
simulated plant (models.plant.PlantModel) and the kalman_filter node."""

from __future__ import annotations

import numpy as np
import pytest
from layout_support import hyd_vector
from scipy.signal import cont2discrete

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.control import kalman_model as km
from vshp_ros.control.discretise import zoh
from vshp_ros.control.kalman import HydraulicKalmanFilter, KalmanOptions, inverse, steady_state_gain
from vshp_ros.models import hydraulics as hyd
from vshp_ros.models.optimal_speed import optimal_speed
from vshp_ros.models.plant import H_ST, OMEGA, G, PlantModel
from vshp_ros.models.steady_state import hydraulic_steady_state
from vshp_ros.nodes import kalman_filter
from vshp_ros.nodes.base import KALMAN, MEASUREMENT, SETPOINTS
from vshp_ros.settings.kalman import KalmanFilterSettings

PERIOD = 0.02


@pytest.fixture(scope="module")
def point(shared):
    p = shared.plant
    omega = optimal_speed(p.rating.p_g0, p.optimal_speed)
    hp = hydraulic_steady_state(p.rating.p_g0, omega, p)
    return hp.state(), np.array([hp.g, omega])


@pytest.fixture(scope="module")
def kfs(cfg) -> KalmanFilterSettings:
    return cfg.node("kalman_filter", KalmanFilterSettings)


def options(kfs, **changes) -> KalmanOptions:
    base = dict(period_s=kfs.period_s, linearisation=kfs.linearisation, gain=kfs.gain,
                q_diag_per_s=kfs.q_diag_per_s, r_diag=kfs.r_diag, p0_diag=kfs.p0_diag, substeps=kfs.substeps)
    base.update(changes)
    return KalmanOptions(**base)


def finite_differences(x, u, plant, eps=1e-6):
    jac = {}
    n_x = hyd.N_STATES
    for name, fun, arg, n in (("a", hyd.rates, 0, n_x), ("b", hyd.rates, 1, 2), ("c", km.outputs, 0, n_x),
                              ("d", km.outputs, 1, 2)):
        cols = []
        for i in range(n):
            e = np.zeros(n)
            e[i] = eps
            plus = fun(x + e, u, plant) if arg == 0 else fun(x, u + e, plant)
            minus = fun(x - e, u, plant) if arg == 0 else fun(x, u - e, plant)
            cols.append((plus - minus) / (2 * eps))
        jac[name] = np.array(cols).T
    return jac


def test_stationary_point_is_stationary_and_outputs_match(shared, point):
    x0, u0 = point
    assert np.abs(hyd.rates(x0, u0, shared.plant)).max() < 1e-12
    y0 = km.outputs(x0, u0, shared.plant)
    assert y0[3] == pytest.approx(shared.plant.rating.p_g0, abs=1e-12)  # P_m = P_g0 (D = 0)
    assert y0[0] == x0[hyd.G] and y0[1] == x0[hyd.H_ST]


@pytest.mark.parametrize("where", ["stationary", "off"])
def test_jacobians_match_finite_differences_of_the_nonlinear_model(shared, point, where):
    x, u = point
    if where == "off":  # far from stationary: throttle flow into the tank, low opening, overspeed
        x, u = hyd_vector(g=0.3, q=0.35, q_hr=0.5, h_st=1.05), np.array([0.25, 1.04])
    lin = km.jacobians(x, u, shared.plant)
    fd = finite_differences(x, u, shared.plant)
    for name in "abcd":
        ref = fd[name]
        assert getattr(lin, name) == pytest.approx(ref, abs=1e-7 * max(1.0, np.abs(ref).max())), name
    # structure the paper's matrices must have: measured g and h_st are states, only P_m sees omega
    eye = np.eye(hyd.N_STATES)
    assert lin.c[0].tolist() == eye[hyd.G].tolist() and lin.c[1].tolist() == eye[hyd.H_ST].tolist()
    assert np.count_nonzero(lin.d) == 1 and lin.d[3, 1] != 0


def test_zoh_discretisation_matches_scipy(shared, point):
    lin = km.jacobians(*point, shared.plant)
    f, g, _ = zoh(lin.a, lin.b, None, PERIOD)
    fd, gd, *_ = cont2discrete((lin.a, lin.b, lin.c, lin.d), PERIOD, method="zoh")
    assert f == pytest.approx(fd, abs=1e-13)
    assert g == pytest.approx(gd, abs=1e-13)


def test_linear_model_predicts_a_small_step_of_the_nonlinear_model(shared, point):
    """The discrete linear model against the RK4 nonlinear model for a small g* step (1 s)."""
    x0, u0 = point
    lin = km.jacobians(x0, u0, shared.plant)
    f, g, _ = zoh(lin.a, lin.b, None, PERIOD)
    du = np.array([-0.01, 0.002])
    x_nl, dx = x0.copy(), np.zeros(hyd.N_STATES)
    for _ in range(50):
        x_nl = hyd.integrate(x_nl, u0 + du, PERIOD, 4, shared.plant)
        dx = f @ dx + g @ du
    assert np.abs(x_nl - x0 - dx).max() < 1e-4  # 3e-5 measured: second order in a 1 % step
    assert np.abs(dx).max() > 5e-3  # and the step did move the state


def simulate(shared, g_ref_of_t, seconds, x_offset=None):
    """Plant (PlantModel) run at 10 ms with the converter following P_m (keeps the speed up);
    yields (t, truth [g, q, q_hr, h_st], y, u = [g*, omega]) every 20 ms."""
    model = PlantModel(shared)
    x, p_g = model.stationary_state()
    g_ref = g_ref_of_t(0.0)
    for k in range(int(round(seconds / 0.01)) + 1):
        t = k * 0.01
        _, out = model.rates(x, p_g, g_ref)
        if k % 2 == 0:
            g_ref = g_ref_of_t(t)
            yield (t, np.array(x[:hyd.N_STATES]), np.array([x[G], x[H_ST], out.h, out.p_m]),
                   np.array([g_ref, x[OMEGA]]))
        x, p_g = model.advance(x, p_g, g_ref, out.p_m, 0.01, 2)


def run_filter(shared, point, opts, g_ref_of_t, seconds, start_error):
    x0, u0 = point
    kf = HydraulicKalmanFilter(shared.plant, opts, x0, u0)
    kf.set_estimate(x0 + start_error)
    rows = []
    for t, truth, y, u in simulate(shared, g_ref_of_t, seconds):
        rows.append((t, *(kf.step(y, u) - truth)))
    return np.array(rows)


def g_steps(t: float) -> float:
    return 0.76 - 0.06 * (t >= 2.0) + 0.1 * (t >= 12.0)


START_ERROR = hyd_vector(g=0.03, q=-0.08, q_hr=0.08, h_st=0.02)


@pytest.mark.parametrize("linearisation", ["fixed", "extended"])
@pytest.mark.parametrize("gain", ["covariance", "steady_state"])
def test_filter_converges_from_a_wrong_initial_estimate(shared, point, kfs, linearisation, gain):
    rows = run_filter(shared, point, options(kfs, linearisation=linearisation, gain=gain), g_steps, 25.0,
                      START_ERROR)
    t, err = rows[:, 0], rows[:, 1:]
    assert np.abs(err[0]).max() > 0.01  # it did start wrong
    late = t >= 20.0
    assert np.abs(err[t >= 1.0, 0]).max() < 1e-4  # g: nearly exact within a second
    # q, q_hr, h_st within 2e-3 after the transients (moderate steps around the point)
    assert np.abs(err[late]).max() < 2e-3
    if linearisation == "extended":
        assert np.abs(err[late]).max() < 1e-4


def test_extended_filter_stays_unbiased_far_from_the_linearisation_point(shared, point, kfs):
    """After a large closing (g 0.76 -> 0.3, as the MPC does after the load drop) the filter
    linearised once is biased in the unmeasured flows; the extended one is not."""
    def close(t: float) -> float:
        return max(0.3, 0.76 - 0.2 * t)

    late = {}
    for lin in ("fixed", "extended"):
        rows = run_filter(shared, point, options(kfs, linearisation=lin), close, 30.0, np.zeros(hyd.N_STATES))
        late[lin] = np.abs(rows[rows[:, 0] >= 20.0, 1:]).max(axis=0)
    assert late["extended"].max() < 1e-4
    assert late["fixed"][1:3].max() > 3e-3  # q or q_hr: the bias the extended filter removes


def test_steady_state_gain_is_the_limit_of_the_time_varying_gain(shared, point, kfs):
    x0, u0 = point
    kf = HydraulicKalmanFilter(shared.plant, options(kfs, linearisation="fixed", gain="covariance"), x0, u0)
    y0 = km.outputs(x0, u0, shared.plant)
    for _ in range(5000):
        kf.step(y0, u0)
    k_ss, _ = steady_state_gain(kf.kf.F, kf.kf.H, kf.kf.Q, kf.kf.R)
    np.testing.assert_allclose(kf.kf.K, k_ss, rtol=1e-6, atol=1e-9)


def test_node_starts_at_the_stationary_point_and_publishes_the_covariance(point):
    scenario, cfg = resolve("steady")
    node = kalman_filter.create(cfg, scenario)
    assert node.period_ticks == 2
    x0, u0 = point
    y0 = km.outputs(x0, u0, cfg.shared().plant)
    meas = m.make(m.PLANT_MEASUREMENT, 0.0, g=y0[0], h_st=y0[1], h=y0[2], p_m=y0[3], omega=u0[1], p_g=0.8)
    node.receive(MEASUREMENT, meas)
    est = node.tick(0.0)[KALMAN]  # no setpoints yet: g* = the stationary g
    assert [getattr(est, s) for s in hyd.STATES] == pytest.approx(x0.tolist(), abs=1e-12)
    cov = np.asarray(est.covariance).reshape(hyd.N_STATES, hyd.N_STATES)
    assert cov == pytest.approx(cov.T, abs=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_node_predicts_only_when_the_measurement_is_not_new(point):
    scenario, cfg = resolve("steady")
    node = kalman_filter.create(cfg, scenario)
    x0, u0 = point
    node.receive(MEASUREMENT, m.make(m.PLANT_MEASUREMENT, 0.0, g=x0[hyd.G], h_st=x0[hyd.H_ST], h=0.95, p_m=0.8,
                                     omega=u0[1], p_g=0.8))
    node.receive(SETPOINTS, m.make(m.SETPOINTS, 0.0, p_g_ref=0.8, g_ref=x0[0] - 0.1, source="pid"))
    node.tick(0.0)
    g1 = node.tick(0.02)[KALMAN].g
    g2 = node.tick(0.04)[KALMAN].g
    assert g2 < g1 < x0[0]  # the servo model closes toward the new g* without a measurement
    assert node.diagnostics()["predict_only_steps"] == 2


@pytest.mark.parametrize(("key", "value", "problem"), [
    ("kalman_filter.q_diag_per_s", [1e-6, 1e-4, 1e-4], f"needs {hyd.N_STATES} values"),
    ("kalman_filter.linearisation", "nonlinear", "not one of"),
    ("kalman_filter.r_diag", [1e-6, 0.0, 1e-5, 1e-5], "out of range"),
])
def test_bad_settings_name_the_key(key, value, problem):
    from vshp_ros.settings.base import SettingsError

    scenario, cfg = resolve("steady", {key: value})
    with pytest.raises(SettingsError, match=problem) as err:
        kalman_filter.create(cfg, scenario)
    assert err.value.key.startswith(key)


def test_the_filters_inverse_is_numpys_bit_for_bit_and_refuses_a_singular_matrix(shared, kfs, point):
    """filterpy's update inverts S = H P H' + R with `inverse` (its `inv` hook)."""
    kf = HydraulicKalmanFilter(shared.plant, options(kfs), *point)
    assert kf.kf.inv is inverse
    rng = np.random.default_rng(5)
    for _ in range(200):
        a = rng.normal(0.0, 1.0, (4, 4))
        s = a @ a.T + np.diag(rng.uniform(1e-6, 1.0, 4))  # an innovation covariance: SPD
        for mat in (s, a):
            assert np.array_equal(inverse(mat), np.linalg.inv(mat))
    with pytest.warns(RuntimeWarning), pytest.raises(np.linalg.LinAlgError):
        inverse(np.array([[1.0, 2.0], [2.0, 4.0]]))
    assert inverse(np.eye(2, dtype=np.float32)).dtype == np.float32
