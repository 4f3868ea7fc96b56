"""vsg_controller: the grid converter's power command from the VSG law, eq. (5).

The law is static (no integration or difference of its own: the ROCOF is the PLL's), so a
held frequency estimate holds the command; steps without a newer estimate are counted."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .. import messages as m
from ..control.vsg import vsg_power
from ..settings.controllers import VsgControllerSettings
from ..settings.plant import SharedSettings
from .base import FREQUENCY, SETPOINTS, VSG_COMMAND, Node, Port
from .plant_simulator import period_ticks
from .plausibility import plausible

NAME = "vsg_controller"


class VsgController(Node):
    name = NAME
    #: the shared (`/**`) parameter groups its model reads (the VSG law, the converter's limits, P_g0)
    shared_groups = ("vsg", "plant.converter", "plant.rating")
    inputs = (
        Port(FREQUENCY, m.FREQUENCY_ESTIMATE, limits=plausible("delta_f", "rocof")),
        Port(SETPOINTS, m.SETPOINTS, limits=plausible("p_g_ref")),
    )
    outputs = (Port(VSG_COMMAND, m.CONVERTER_COMMAND),)

    def __init__(self, shared: SharedSettings, own: VsgControllerSettings, tick_s: float):
        super().__init__()
        self.tick_s = tick_s
        self.period_ticks = period_ticks(own.period_s, tick_s)
        self.stale_after_s = own.stale_after_periods * own.period_s
        self.vsg = shared.vsg
        self.converter = shared.plant.converter
        self.p_g_ref = shared.plant.rating.p_g0  # until the first setpoint arrives
        self.saturated_steps = 0
        self.held_ref_steps = 0
        self.held_frequency_steps = 0  # no frequency estimate newer than the previous step's
        self._last_freq_ns: int | None = None

    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        freq, sp = inputs[FREQUENCY], inputs[SETPOINTS]
        if SETPOINTS in self.stale:
            self.held_ref_steps += 1  # keep the last P_g*: a stale reference is not trusted as new
        elif sp is not None:
            self.p_g_ref = sp.p_g_ref
        if freq is not None:
            ns = m.stamp_ns(freq)
            self.held_frequency_steps += self._last_freq_ns is not None and ns <= self._last_freq_ns
            self._last_freq_ns = max(ns, self._last_freq_ns or ns)
        delta_f, rocof = (freq.delta_f, freq.rocof) if freq is not None else (0.0, 0.0)
        c = self.converter
        out = vsg_power(self.p_g_ref, delta_f, rocof, self.vsg.k_p, self.vsg.k_d_s, c.p_min, c.p_max)
        self.saturated_steps += out.saturated
        return {VSG_COMMAND: m.maker(m.CONVERTER_COMMAND)(t, p_g_cmd=out.p_g_cmd, saturated=out.saturated)}

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out.update(saturated_steps=self.saturated_steps, held_reference_steps=self.held_ref_steps,
                   held_frequency_steps=self.held_frequency_steps)
        return out


def create(cfg: Any, scenario: Any) -> VsgController:
    tick_s = cfg.base_tick_s()
    return VsgController(cfg.shared(), cfg.settings_of(NAME), tick_s)
