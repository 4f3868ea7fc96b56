"""pid_governor: the paper's comparison turbine controller (replaces mpc_controller): a PI
guide vane governor on omega - omega*(P_g), with P_g* held at P_g0."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .. import messages as m
from ..control.pid_governor import PidGovernor
from ..models.optimal_speed import optimal_speed
from ..models.steady_state import hydraulic_steady_state
from ..settings.controllers import PidGovernorSettings
from ..settings.nodes import PlantSimulatorSettings
from ..settings.plant import SharedSettings
from .base import MEASUREMENT, SETPOINTS, Node, Port
from .plant_simulator import period_ticks
from .plausibility import plausible

NAME = "pid_governor"


class PidGovernorNode(Node):
    name = NAME
    inputs = (Port(MEASUREMENT, m.PLANT_MEASUREMENT, limits=plausible("omega", "p_g")),)
    outputs = (Port(SETPOINTS, m.SETPOINTS),)

    def __init__(self, shared: SharedSettings, own: PidGovernorSettings, tick_s: float):
        super().__init__()
        self.own = own
        self.tick_s = tick_s
        self.period_ticks = period_ticks(own.period_s, tick_s)
        self.stale_after_s = own.stale_after_periods * own.period_s
        plant = shared.plant
        self.speed_curve = plant.optimal_speed
        self.p_g_ref = plant.rating.p_g0
        g_0 = hydraulic_steady_state(self.p_g_ref, optimal_speed(self.p_g_ref, self.speed_curve), plant).g
        self.governor = PidGovernor(own.k_p, own.k_i_per_s, own.g_ref_min, own.g_ref_max,
                                    own.rate_max_per_s, own.period_s, g_0, max_gap_s=self.stale_after_s)
        self._last_meas_ns: int | None = None
        self.rate_limited_steps = 0
        self.range_limited_steps = 0
        self.held_steps = 0

    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        meas = inputs[MEASUREMENT]
        ns = m.stamp_ns(meas) if meas is not None else None
        last = self._last_meas_ns
        if meas is None or self.stale or (last is not None and ns <= last):  # no newer speed: hold g*
            self.held_steps += meas is not None
        else:
            dt = None if last is None else (ns - last) * 1e-9  # elapsed time between the samples used
            self._last_meas_ns = ns
            out = self.governor.step(meas.omega, optimal_speed(meas.p_g, self.speed_curve), dt)
            self.rate_limited_steps += out.rate_limited
            self.range_limited_steps += out.range_limited
        return {SETPOINTS: m.make(m.SETPOINTS, t, p_g_ref=self.p_g_ref, g_ref=self.governor.g_ref, source="pid")}

    def hard_limits(self) -> dict[str, float]:
        return self.hard_limits_of(None, self.own)

    @classmethod
    def hard_limits_of(cls, shared: Any, own: PidGovernorSettings) -> dict[str, float]:
        """The g* limits this controller promises, for the run's violation check."""
        return {"g_ref_min": own.g_ref_min, "g_ref_max": own.g_ref_max,
                "g_ref_rate_max_per_s": own.rate_max_per_s, "setpoint_period_s": own.period_s}

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out.update(rate_limited_steps=self.rate_limited_steps, range_limited_steps=self.range_limited_steps,
                   held_steps=self.held_steps, k_p=self.own.k_p, k_i_per_s=self.own.k_i_per_s)
        return out


def create(cfg: Any, scenario: Any) -> PidGovernorNode:
    tick_s = cfg.node("plant_simulator", PlantSimulatorSettings).period_s
    return PidGovernorNode(cfg.shared(), cfg.node(NAME, PidGovernorSettings), tick_s)
