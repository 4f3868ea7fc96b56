"""Kalman filter of the hydraulic states (paper, Section V) on `filterpy.kalman.KalmanFilter`.

x = [g, q, q_hr, h_st], y = [g, h_st, h, P_m], u = [g*, omega]. The filter works in
deviations from the initial stationary point x_0 (models.steady_state at P_g0, omega*(P_g0)).

- linearisation "fixed" (the paper): eqs. (1)-(3) linearised once at x_0, discretised by
  zero-order hold at the filter period; prediction and measurement are that linear model.
- linearisation "extended": an extended KF; each step the nonlinear eqs. (1)-(3) predict
  the state (RK4 with u held) and are re-linearised at the current estimate for the
  covariance and the measurement Jacobian. Far from x_0 (after a load step g falls from 0.76
  to below 0.3) the fixed model's P_m and h are biased and so are q and q_hr.
- Q is a continuous-time intensity (the paper's filter is continuous-time), Q_d = Q T per
  period; R is the covariance of one sample.
- Each prediction covers the elapsed time between the measurements it joins (the difference of
  their stamps), in steps of at most the filter period: F, G and Q_d at that step length.
- gain "covariance": the time-varying KF gain; "steady_state": the paper's gain from the
  discrete algebraic Riccati equation (scipy solve_discrete_are) of the current linear model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg import solve_discrete_are

from ..models import hydraulics as hyd
from ..models.timebase import REL_TOL, STEP_TOL_S
from ..settings.plant import PlantSettings
from . import kalman_model as km
from .discretise import zoh

G_MIN = 1e-3  # the turbine model divides by g: evaluate it no closer to a closed vane

try:  # the LAPACK gufunc behind numpy.linalg.inv
    from numpy.linalg._umath_linalg import inv as _lapack_inv
except ImportError:  # pragma: no cover - another numpy: its public inv
    _lapack_inv = None


def inverse(a: np.ndarray) -> np.ndarray:
    """`numpy.linalg.inv(a)` of a float64 matrix, bit for bit (the same LAPACK gufunc), without
    its argument checks and error-state switching, which cost more than the inverse of the
    filter's 4 x 4 innovation covariance each update: filterpy's `KalmanFilter.inv` hook. A
    singular matrix (the gufunc's all-NaN result, after numpy's RuntimeWarning; never the
    filter's S = H P H' + R with R > 0) goes to numpy.linalg.inv, which raises LinAlgError.
    test/test_kalman.py checks the two agree bit for bit."""
    if _lapack_inv is None or a.dtype != np.float64:
        return np.linalg.inv(a)
    out = _lapack_inv(a, signature="d->d")
    if out.size and math.isnan(out.item(0)):
        return np.linalg.inv(a)
    return out


@dataclass(frozen=True)
class KalmanOptions:
    period_s: float
    linearisation: str  # "fixed" | "extended"
    gain: str  # "covariance" | "steady_state"
    q_diag_per_s: tuple[float, ...]  # process noise intensity (continuous time), pu^2/s
    r_diag: tuple[float, ...]  # measurement noise covariance
    p0_diag: tuple[float, ...]  # initial error covariance
    substeps: int  # RK4 substeps of the nonlinear prediction


def steady_state_gain(f: np.ndarray, h: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state KF gain K = P H' (H P H' + R)^-1 with P the prior covariance solving the
    discrete algebraic Riccati equation P = F P F' - F P H'(H P H' + R)^-1 H P F' + Q.
    Returns (K, P prior)."""
    p = solve_discrete_are(f.T, h.T, q, r)
    k = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    return k, p


class HydraulicKalmanFilter:
    def __init__(self, plant: PlantSettings, opts: KalmanOptions, x_0: np.ndarray, u_0: np.ndarray):
        if opts.linearisation not in ("fixed", "extended") or opts.gain not in ("covariance", "steady_state"):
            raise ValueError(f"unknown Kalman filter option {opts.linearisation!r}/{opts.gain!r}")
        self.plant, self.opts = plant, opts
        self.x_0, self.u_0 = np.asarray(x_0, float), np.asarray(u_0, float)
        self.y_0 = km.outputs(self.x_0, self.u_0, plant)
        self.lin_0 = km.jacobians(self.x_0, self.u_0, plant)
        f, g, _ = zoh(self.lin_0.a, self.lin_0.b, None, opts.period_s)
        kf = KalmanFilter(dim_x=hyd.N_STATES, dim_z=4, dim_u=2)
        kf.x = np.zeros(hyd.N_STATES)
        kf.F, kf.B, kf.H = f, g, self.lin_0.c.copy()
        # the paper's filter is continuous-time: Q is an intensity, Q_d = Q T per period
        kf.Q, kf.R = np.diag(opts.q_diag_per_s) * opts.period_s, np.diag(opts.r_diag)
        kf.P = np.diag(opts.p0_diag)
        kf.inv = inverse  # S^-1 in filterpy's update
        self.kf = kf
        self.steady = opts.gain == "steady_state"
        if self.steady:
            kf.K, kf.P = steady_state_gain(f, kf.H, kf.Q, kf.R)
        self.u_prev: np.ndarray | None = None
        self._zoh_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {round(opts.period_s * 1e6): (f, g)}

    @property
    def x(self) -> np.ndarray:
        """The estimate [g, q, q_hr, h_st] (absolute, per unit)."""
        return self.x_0 + self.kf.x

    @property
    def covariance(self) -> np.ndarray:
        """Error covariance of the estimate (posterior; the Riccati prior's posterior in
        steady-state mode)."""
        if self.steady:
            i_kh = np.eye(hyd.N_STATES) - self.kf.K @ self.kf.H
            return i_kh @ self.kf.P
        return self.kf.P

    def set_estimate(self, x: np.ndarray) -> None:
        self.kf.x = np.asarray(x, float) - self.x_0

    def _safe(self, x: np.ndarray) -> np.ndarray:
        x = np.array(x, float)
        x[km.G] = max(x[km.G], G_MIN)
        return x

    def _safe_estimate(self) -> np.ndarray:
        """_safe(self.x), without the copy of the fresh sum."""
        x = self.x_0 + self.kf.x
        x[km.G] = max(x[km.G], G_MIN)
        return x

    def _zoh(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """F, G of the fixed linear model at step length dt_s (cached per microsecond)."""
        key = round(dt_s * 1e6)
        fg = self._zoh_cache.get(key)
        if fg is None:
            f, g, _ = zoh(self.lin_0.a, self.lin_0.b, None, key * 1e-6)
            fg = self._zoh_cache[key] = (f, g)
        return fg

    def _chunks(self, dt_s: float | None) -> list[float]:
        """dt_s (default: one period) as equal steps of at most one period."""
        period = self.opts.period_s
        if dt_s is None or abs(dt_s - period) <= STEP_TOL_S:
            return [period]
        if not dt_s > 0:
            return []
        n = max(1, math.ceil(dt_s / period - REL_TOL))
        return [dt_s / n] * n

    def predict(self, u: np.ndarray, dt_s: float | None = None) -> None:
        """Propagate the estimate over dt_s (default: one period) with u = [g*, omega] held,
        in steps of at most one filter period."""
        for h in self._chunks(dt_s):
            self._predict_once(np.asarray(u, float), h)

    def _predict_once(self, u: np.ndarray, h: float) -> None:
        kf, opts = self.kf, self.opts
        nominal = abs(h - opts.period_s) <= STEP_TOL_S
        q = kf.Q if nominal else np.diag(opts.q_diag_per_s) * h
        if opts.linearisation == "fixed":
            du = u - self.u_0
            if nominal:
                if self.steady:
                    kf.predict_steadystate(u=du)
                else:
                    kf.predict(u=du)
                return
            f, g = self._zoh(h)
            if self.steady:
                kf.x = f @ kf.x + g @ du
            else:
                kf.predict(u=du, B=g, F=f, Q=q)
            return
        x = self._safe_estimate()
        a, b = hyd.state_jacobians(x, u, self.plant)  # km.jacobians' C and D are not needed here
        f, _, _ = zoh(a, b, None, h)
        x_next = hyd.integrate(x, u, h, opts.substeps, self.plant)
        if self.steady:
            kf.F = f
        else:
            kf.predict(F=f, Q=q)
        kf.x = x_next - self.x_0
        kf.x_prior = kf.x.copy()

    def predicted(self, u: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(estimate, covariance) dt_s ahead with u held, leaving the filter as it is: what a
        consumer should see at a time later than the newest measurement."""
        x, p = self.x.copy(), self.covariance.copy()
        u = np.asarray(u, float)
        for h in self._chunks(dt_s):
            if self.opts.linearisation == "fixed":
                f, g = self._zoh(h)
                x = self.x_0 + f @ (x - self.x_0) + g @ (u - self.u_0)
            else:
                xs = self._safe(x)
                a, b = hyd.state_jacobians(xs, u, self.plant)
                f, _, _ = zoh(a, b, None, h)
                x = hyd.integrate(xs, u, h, self.opts.substeps, self.plant)
            p = f @ p @ f.T + np.diag(self.opts.q_diag_per_s) * h
        return x, p

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        """Correct with the measurement y = [g, h_st, h, P_m] taken with u = [g*, omega]."""
        kf = self.kf
        if self.opts.linearisation == "fixed":
            z = y - self.y_0 - self.lin_0.d @ (u - self.u_0)
        else:
            x = self._safe_estimate()
            y_hat, c = km.measurement(x, u, self.plant)
            kf.H = c
            # residual y - h(x, u) expressed as z - H dx, the form filterpy's update expects
            z = y - y_hat + c @ kf.x
            if self.steady:
                kf.K, kf.P = steady_state_gain(kf.F, kf.H, kf.Q, kf.R)
        if self.steady:
            kf.update_steadystate(z)
        else:  # H given: filterpy then takes z as the (dim_z,) vector it is, without reshaping it
            kf.update(z, H=kf.H)

    def step(self, y: np.ndarray, u: np.ndarray, u_interval: np.ndarray | None = None) -> np.ndarray:
        """One filter period: predict over the period just ended with `u_interval` (the input
        the plant had over it; default: the previous step's input held), then correct with y
        measured now under input u. Returns the estimate."""
        y, u = np.asarray(y, float), np.asarray(u, float)
        if self.u_prev is not None:
            self.predict(self.u_prev if u_interval is None else np.asarray(u_interval, float))
        self.update(y, u)
        self.u_prev = u
        return self.x
