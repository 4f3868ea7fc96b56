"""pll_estimator: grid frequency and ROCOF from the voltage angle (type-2 PLL), and the grid
power balance of eq. (7) for the MPC.

Each step uses the newest voltage sample; the PLL and the filters of eq. (7) advance over the
time between its stamp and that of the sample used before (never an assumed period). A step
without a newer sample (late, repeated or out of order) holds the estimates; samples skipped
in between only lengthen the next step. Both are counted, as are relocks after a gap longer
than the staleness window (docs/architecture.md §4, realtime rules)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .. import messages as m
from ..control.pll import TypeTwoPll
from ..control.power_balance import PowerBalanceEstimator
from ..settings.estimator import PllEstimatorSettings
from ..settings.plant import SharedSettings
from .base import EVENTS, FREQUENCY, MEASUREMENT, POWER_BALANCE, VOLTAGE, Node, Port
from .plant_simulator import period_ticks
from .plausibility import plausible

NAME = "pll_estimator"


class PllEstimator(Node):
    name = NAME
    #: the shared (`/**`) parameter groups its model reads (f_nominal, and H_g,v and D_m of the power balance)
    shared_groups = ("plant.rating", "tso")
    inputs = (
        Port(VOLTAGE, m.VOLTAGE_PHASOR, limits=plausible("magnitude", "angle")),
        Port(MEASUREMENT, m.PLANT_MEASUREMENT, limits=plausible("p_g")),
        Port(EVENTS, m.GRID_EVENT, qos="latched", limits=plausible("h_grid")),
    )
    outputs = (Port(FREQUENCY, m.FREQUENCY_ESTIMATE), Port(POWER_BALANCE, m.POWER_BALANCE))
    required_inputs = (VOLTAGE, MEASUREMENT)

    def __init__(self, shared: SharedSettings, own: PllEstimatorSettings, tick_s: float):
        super().__init__()
        self.own = own
        self.tick_s = tick_s
        self.period_ticks = period_ticks(own.period_s, tick_s)
        self.stale_after_s = own.stale_after_periods * own.period_s
        self.pll = TypeTwoPll.designed(own.pll.bandwidth_rad_s, own.pll.damping, own.period_s,
                                       shared.plant.rating.f_nominal_hz, max_gap_s=self.stale_after_s)
        pb = own.power_balance
        self.balance = PowerBalanceEstimator(shared.h_grid_v, shared.tso.d_m, pb.omega_f_rad_s,
                                             pb.omega_fdot_rad_s, own.period_s)
        self._last_voltage_ns: int | None = None
        self._last_event_ns: int | None = None
        self._last: tuple[Any, Any] | None = None
        self.held_steps = 0  # steps without a newer voltage sample: estimates held
        self.old_samples = 0  # of those, the newest sample was older than the one used before
        self.skipped_samples = 0  # nominal periods between consecutive samples used, minus one
        self.longest_gap_s = 0.0
        self.h_grid_updates = 0
        self._p_g_used: float | None = None  # the P_g the power balance used last
        self.held_p_g_steps = 0  # steps with a fresh angle but a stale measurement: P_g held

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
        last = self._last_voltage_ns
        if VOLTAGE in self.stale or (last is not None and ns <= last):
            # no newer angle sample (or a stale one): hold the last estimates rather than read a
            # frozen angle as a frequency drop. A stale measurement alone holds only its P_g
            # (below): the fresh angle still gives the frequency.
            self.held_steps += 1
            self.old_samples += last is not None and ns < last
            if self._last is None:
                return {}
            return self._messages(t, *self._last)
        dt = None
        if last is not None:
            dt = (ns - last) * 1e-9
            self.skipped_samples += max(0, round(dt / self.own.period_s) - 1)
            self.longest_gap_s = max(self.longest_gap_s, dt)
        self._last_voltage_ns = ns
        f = self.pll.step(voltage.angle, dt)
        if MEASUREMENT not in self.stale or self._p_g_used is None:
            self._p_g_used = meas.p_g
        else:
            self.held_p_g_steps += 1  # stale measurement: P_g held, the frequency still fresh
        b = self.balance.step(self._p_g_used, f.delta_f, f.rocof, dt)
        self._last = (f, b)
        return self._messages(t, f, b)

    @staticmethod
    def _messages(t: float, f: Any, b: Any) -> dict[str, Any]:
        return {FREQUENCY: m.maker(m.FREQUENCY_ESTIMATE)(t, delta_f=f.delta_f, rocof=f.rocof),
                POWER_BALANCE: m.maker(m.POWER_BALANCE)(t, p_pb=b.p_pb, delta_f_filtered=b.delta_f_filtered,
                                      rocof_filtered=b.rocof_filtered, h_grid=b.h_grid)}

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out.update(held_steps=self.held_steps, old_samples=self.old_samples,
                   skipped_samples=self.skipped_samples, relocks=self.pll.relocks,
                   longest_gap_s=self.longest_gap_s, held_p_g_steps=self.held_p_g_steps,
                   h_grid_updates=self.h_grid_updates, h_grid=self.balance.h_grid,
                   pll_gains={"k_p": self.pll.gains.k_p, "k_i": self.pll.gains.k_i})
        return out


def create(cfg: Any, scenario: Any) -> PllEstimator:
    tick_s = cfg.base_tick_s()
    return PllEstimator(cfg.shared(), cfg.settings_of(NAME), tick_s)
