"""pll_estimator: grid frequency and ROCOF from the voltage angle (type-2 PLL), and the grid
power balance of eq. (7) for the MPC."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .. import messages as m
from ..control.pll import TypeTwoPll, pll_gains
from ..control.power_balance import PowerBalanceEstimator
from ..settings.estimator import PllEstimatorSettings
from ..settings.nodes import PlantSimulatorSettings
from ..settings.plant import SharedSettings
from .base import EVENTS, FREQUENCY, MEASUREMENT, POWER_BALANCE, VOLTAGE, Node, Port
from .plant_simulator import period_ticks

NAME = "pll_estimator"


class PllEstimator(Node):
    name = NAME
    inputs = (
        Port(VOLTAGE, m.VOLTAGE_PHASOR, limits={"magnitude": (0.0, 2.0), "angle": (-math.pi, math.pi)}),
        Port(MEASUREMENT, m.PLANT_MEASUREMENT, limits={"p_g": (-2.0, 3.0)}),
        Port(EVENTS, m.GRID_EVENT, qos="latched", limits={"h_grid": (0.0, 1e4)}),
    )
    outputs = (Port(FREQUENCY, m.FREQUENCY_ESTIMATE), Port(POWER_BALANCE, m.POWER_BALANCE))
    required_inputs = (VOLTAGE, MEASUREMENT)

    def __init__(self, shared: SharedSettings, own: PllEstimatorSettings, tick_s: float):
        super().__init__()
        self.own = own
        self.tick_s = tick_s
        self.period_ticks = period_ticks(own.period_s, tick_s)
        self.stale_after_s = own.stale_after_periods * own.period_s
        gains = pll_gains(own.pll.bandwidth_rad_s, own.pll.damping, own.period_s)
        self.pll = TypeTwoPll(gains, own.period_s, shared.plant.rating.f_nominal_hz)
        pb = own.power_balance
        self.balance = PowerBalanceEstimator(shared.h_grid_v, shared.tso.d_m, pb.omega_f_rad_s,
                                             pb.omega_fdot_rad_s, own.period_s)
        self._last_voltage_ns: int | None = None
        self._last_event_ns: int | None = None
        self._last: tuple[Any, Any] | None = None
        self.held_steps = 0
        self.h_grid_updates = 0

    def _take_event(self, event: Any) -> None:
        if event is None or not self.own.power_balance.h_grid_from_events:
            return
        ns = m.stamp_ns(event)
        if ns != self._last_event_ns:
            self._last_event_ns = ns
            self.balance.set_h_grid(event.h_grid)
            self.h_grid_updates += 1

    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        voltage, meas = inputs[VOLTAGE], inputs[MEASUREMENT]
        if voltage is None or meas is None:
            return {}
        self._take_event(inputs[EVENTS])
        ns = m.stamp_ns(voltage)
        if self.stale or ns == self._last_voltage_ns:
            # no new angle sample (or stale inputs): hold the last estimates rather than read a
            # frozen angle as a frequency drop
            self.held_steps += 1
            if self._last is None:
                return {}
            f, b = self._last
            return {FREQUENCY: m.make(m.FREQUENCY_ESTIMATE, t, delta_f=f.delta_f, rocof=f.rocof),
                    POWER_BALANCE: m.make(m.POWER_BALANCE, t, p_pb=b.p_pb, delta_f_filtered=b.delta_f_filtered,
                                          rocof_filtered=b.rocof_filtered, h_grid=b.h_grid)}
        self._last_voltage_ns = ns
        f = self.pll.step(voltage.angle)
        b = self.balance.step(meas.p_g, f.delta_f, f.rocof)
        self._last = (f, b)
        return {FREQUENCY: m.make(m.FREQUENCY_ESTIMATE, t, delta_f=f.delta_f, rocof=f.rocof),
                POWER_BALANCE: m.make(m.POWER_BALANCE, t, p_pb=b.p_pb, delta_f_filtered=b.delta_f_filtered,
                                      rocof_filtered=b.rocof_filtered, h_grid=b.h_grid)}

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out.update(held_steps=self.held_steps, h_grid_updates=self.h_grid_updates, h_grid=self.balance.h_grid,
                   pll_gains={"k_p": self.pll.gains.k_p, "k_i": self.pll.gains.k_i})
        return out


def create(cfg: Any, scenario: Any) -> PllEstimator:
    tick_s = cfg.node("plant_simulator", PlantSimulatorSettings).period_s
    return PllEstimator(cfg.shared(), cfg.node(NAME, PllEstimatorSettings), tick_s)
