"""kalman_filter: estimates of the hydraulic states (models/layout.py HYDRAULIC_STATES) for the MPC.

The filter's time base is the stamps of the measurements it uses: each update predicts over
the time since the previous measurement used (never an assumed period). A step without a newer
measurement (late, repeated, out of order, or stale) updates nothing and is counted; what the
node publishes at its time t is the newest posterior, predicted from that measurement's stamp
to t when t is later (and the measurement not stale: then the posterior is held)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import messages as m
from ..control.kalman import HydraulicKalmanFilter, KalmanOptions
from ..models.layout import HYDRAULIC_STATES
from ..models.optimal_speed import optimal_speed
from ..models.steady_state import hydraulic_steady_state
from ..models.timebase import TIME_TOL_S
from ..settings.kalman import KalmanFilterSettings
from ..settings.plant import SharedSettings
from .base import KALMAN, MEASUREMENT, SETPOINTS, Node, Port
from .plant_simulator import period_ticks
from .plausibility import plausible

NAME = "kalman_filter"


class KalmanFilterNode(Node):
    name = NAME
    #: the shared (`/**`) parameter groups its model reads (the hydraulic model)
    shared_groups = ("plant",)
    inputs = (
        Port(MEASUREMENT, m.PLANT_MEASUREMENT, limits=plausible("g", "h_st", "h", "p_m", "omega")),
        Port(SETPOINTS, m.SETPOINTS, limits=plausible("g_ref")),
    )
    outputs = (Port(KALMAN, m.HYDRAULIC_ESTIMATE),)
    required_inputs = (MEASUREMENT,)

    def __init__(self, shared: SharedSettings, own: KalmanFilterSettings, tick_s: float):
        super().__init__()
        self.tick_s = tick_s
        self.period_ticks = period_ticks(own.period_s, tick_s)
        self.stale_after_s = own.stale_after_periods * own.period_s
        plant = shared.plant
        omega_0 = optimal_speed(plant.rating.p_g0, plant.optimal_speed)
        hp = hydraulic_steady_state(plant.rating.p_g0, omega_0, plant)
        opts = KalmanOptions(period_s=own.period_s, linearisation=own.linearisation, gain=own.gain,
                             q_diag_per_s=own.q_diag_per_s, r_diag=own.r_diag, p0_diag=own.p0_diag,
                             substeps=own.substeps)
        self.filter = HydraulicKalmanFilter(plant, opts, hp.state(), np.array([hp.g, omega_0]))
        self.setpoint_delay_s = own.setpoint_delay_s
        self._last_meas_ns: int | None = None
        self._t_prev: float | None = None
        self._omega_prev = omega_0
        self._g_in_force = hp.g  # g* the plant had at the previous step
        self.updates = 0
        self.predict_only_steps = 0  # steps without a newer measurement
        self.old_samples = 0  # of those, the newest measurement was older than the one used
        self.predicted_steps = 0  # steps publishing the estimate predicted past its measurement

    def _interval_g_ref(self, t: float, sp: Any) -> tuple[float, float]:
        """(g* averaged over the period just ended, g* in force at t): the newest setpoint
        takes effect `setpoint_delay_s` after its stamp, possibly inside the period."""
        g_start = self._g_in_force
        if sp is None or sp.g_ref == g_start:  # nothing new (the governor re-sends the applied g* each period)
            return g_start, g_start
        t_apply = m.stamp_ns(sp) * 1e-9 + self.setpoint_delay_s
        g_new = sp.g_ref
        if t_apply >= t - TIME_TOL_S:
            return g_start, g_start
        if self._t_prev is None or t_apply <= self._t_prev + TIME_TOL_S:
            return g_new, g_new
        frac = (t_apply - self._t_prev) / (t - self._t_prev)
        return frac * g_start + (1.0 - frac) * g_new, g_new

    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        meas, sp = inputs[MEASUREMENT], inputs[SETPOINTS]
        if meas is None:
            return {}
        ns = m.stamp_ns(meas)
        last = self._last_meas_ns
        if not self.stale and (last is None or ns > last):
            t_meas = ns * 1e-9
            g_mean, g_now = self._interval_g_ref(t_meas, sp)
            if self._t_prev is not None:
                self.filter.predict(np.array([g_mean, 0.5 * (self._omega_prev + meas.omega)]), t_meas - self._t_prev)
            self._last_meas_ns = ns
            self.filter.update(np.array([meas.g, meas.h_st, meas.h, meas.p_m]), np.array([g_now, meas.omega]))
            self.updates += 1
            self._t_prev, self._omega_prev, self._g_in_force = t_meas, meas.omega, g_now
        else:  # no newer measurement: nothing to correct with
            self.predict_only_steps += 1
            self.old_samples += last is not None and ns < last
        ahead = t - self._t_prev if self._t_prev is not None else 0.0
        if ahead > TIME_TOL_S and not self.stale:  # the newest measurement is older than t: predict the
            # estimate to t (within the staleness window; beyond it the estimate is held)
            g_mean, _ = self._interval_g_ref(t, sp)
            x, cov = self.filter.predicted(np.array([g_mean, self._omega_prev]), ahead)
            self.predicted_steps += 1
        else:
            x, cov = self.filter.x, self.filter.covariance
        return {KALMAN: m.maker(m.HYDRAULIC_ESTIMATE)(t, **dict(zip(HYDRAULIC_STATES, x.tolist(), strict=True)),
                                                      covariance=cov.reshape(-1))}

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out.update(updates=self.updates, predict_only_steps=self.predict_only_steps,
                   old_samples=self.old_samples, predicted_steps=self.predicted_steps,
                   linearisation=self.filter.opts.linearisation, gain=self.filter.opts.gain)
        return out


def create(cfg: Any, scenario: Any) -> KalmanFilterNode:
    tick_s = cfg.base_tick_s()
    return KalmanFilterNode(cfg.shared(), cfg.settings_of(NAME), tick_s)
