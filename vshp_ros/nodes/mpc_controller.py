"""mpc_controller: the MPC of docs/architecture.md §9 every 200 ms. Reads the KF's hydraulic estimate, the
PLL's Δf, the power balance P_pb (with H_g,v, so a unit trip updates the model) and the
measured ω and P_g; publishes its setpoint request (P_g*, g*) on /vshp/mpc/setpoints and its
diagnostics. The local governor (pid_governor) applies the request on /vshp/setpoints while the
MPC is healthy; the MPC reads the applied setpoint back, so that each step starts from the g*
and P_g* actually applied (bumpless after the governor had control)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import messages as m
from ..control.mpc.controller import MpcController, MpcInputs, MpcOutput
from ..models.layout import HYDRAULIC_STATES
from ..settings.mpc import MpcSettings
from ..settings.plant import SharedSettings
from .base import FREQUENCY, KALMAN, MEASUREMENT, MPC_DIAGNOSTICS, MPC_SETPOINTS, POWER_BALANCE, SETPOINTS, Node, Port
from .plant_simulator import period_ticks
from .plausibility import plausible

NAME = "mpc_controller"
#: a slack above this (in its constraint's unit) counts as a relaxed soft constraint (diagnostics)
SLACK_USED = 1e-6


def _finite(x: float) -> float:
    """Messages carry no NaN (receivers reject them): an unknown cost or ω* goes out as 0."""
    return x if math.isfinite(x) else 0.0


class MpcControllerNode(Node):
    name = NAME
    #: the shared (`/**`) parameter groups its model reads (its prediction model:
    #: plant, VSG law, grid inertia and damping)
    shared_groups = ("plant", "vsg", "tso")
    inputs = (
        Port(KALMAN, m.HYDRAULIC_ESTIMATE,
             limits=plausible(*HYDRAULIC_STATES)),
        Port(FREQUENCY, m.FREQUENCY_ESTIMATE, limits=plausible("delta_f", "rocof")),
        Port(POWER_BALANCE, m.POWER_BALANCE, limits=plausible("p_pb", "h_grid")),
        Port(MEASUREMENT, m.PLANT_MEASUREMENT, limits=plausible("omega", "p_g")),
        Port(SETPOINTS, m.SETPOINTS, limits=plausible("g_ref", "p_g_ref")),  # the applied setpoint
    )
    outputs = (Port(MPC_SETPOINTS, m.SETPOINTS), Port(MPC_DIAGNOSTICS, m.MPC_DIAGNOSTICS))
    required_inputs = (KALMAN, FREQUENCY, POWER_BALANCE, MEASUREMENT)

    def __init__(self, shared: SharedSettings, own: MpcSettings, tick_s: float, solver: str | None = None):
        super().__init__()
        self.own = own
        self.tick_s = tick_s
        self.period_ticks = period_ticks(own.period_s, tick_s)
        self.stale_after_s = own.stale_after_periods * own.period_s
        self.controller = MpcController(shared, own, solver)
        self.controller.deadlines = False  # until set_clock says realtime
        self.waiting_steps = 0
        self.resynced_steps = 0  # steps whose applied setpoint was not this MPC's last request
        self.slack_steps = 0  # steps whose plan relaxed a soft constraint (a slack above SLACK_USED)
        self.slack_max = 0.0
        self.last_status = ""
        self._t_last: float | None = None

    def set_clock(self, clock: str) -> None:
        super().set_clock(clock)
        self.controller.deadlines = clock == "realtime"

    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        kf, fr, pb, meas = (inputs[topic] for topic in self.required_inputs)
        ctl = self.controller
        if kf is None or fr is None or pb is None or meas is None:
            self.waiting_steps += 1  # nothing to act on yet: the plant holds its initial commands
            return {}
        applied = inputs[SETPOINTS]
        if applied is not None and ctl.u_applied is not None:  # start from what is applied (bumpless)
            if applied.p_g_ref != ctl.u_applied[0] or applied.g_ref != ctl.u_applied[1]:
                self.resynced_steps += 1
            lay = ctl.layout  # within the hard ranges: nothing outside them can be applied (servo, converter)
            ctl.u_applied = np.array([min(lay.p_ref_hi, max(lay.p_ref_lo, applied.p_g_ref)),
                                      min(lay.g_hi, max(lay.g_lo, applied.g_ref))])
        if self.stale and ctl.u_applied is not None:
            # the shifted plan advances by the MPC steps elapsed since the last step (more than
            # one when this node was late or stalled), not by one assumed period
            elapsed = t - self._t_last if self._t_last is not None else self.period_s
            out = ctl.stale_step(max(1, round(elapsed / self.period_s)))
        else:
            out = ctl.step(MpcInputs.of(kf, delta_f=fr.delta_f, rocof=fr.rocof, omega=meas.omega, p_g=meas.p_g,
                                        p_pb=pb.p_pb, h_grid=pb.h_grid))
        self._t_last = t
        self.last_status = out.status
        slack = max(out.slacks.values(), default=0.0)
        if slack > SLACK_USED:
            self.slack_steps += 1
            self.slack_max = max(self.slack_max, slack)
        return {MPC_SETPOINTS: m.maker(m.SETPOINTS)(t, p_g_ref=out.p_g_ref, g_ref=out.g_ref, source=out.source),
                MPC_DIAGNOSTICS: self._diagnostics_msg(t, out)}

    def _diagnostics_msg(self, t: float, out: MpcOutput) -> Any:
        ctl = self.controller
        return m.maker(m.MPC_DIAGNOSTICS)(
            t, status=out.status, solver=out.solver, solve_time_ms=out.solve_time_ms,
            step_time_ms=out.step_time_ms, iterations=out.iterations, cost=_finite(out.cost),
            slack_q=out.slacks.get("q", 0.0), slack_h_st=out.slacks.get("h_st", 0.0),
            slack_omega=out.slacks.get("omega", 0.0), omega_ref=_finite(out.omega_ref),
            failures=ctl.counts["failures"], stale_inputs=ctl.counts["stale"],
            predicted_omega=out.predicted_omega, predicted_h_st=out.predicted_h_st,
            predicted_g_ref=out.predicted_g_ref, predicted_p_g_ref=out.predicted_p_g_ref,
        )

    def hard_limits(self) -> dict[str, float]:
        return self.hard_limits_of(None, self.own)

    @classmethod
    def hard_limits_of(cls, shared: Any, own: MpcSettings, run: tuple[str, ...] = ()) -> dict[str, float]:
        """The setpoint limits this controller promises, for the run's violation check."""
        lim = own.limits
        return {"g_ref_min": lim.g_ref_min, "g_ref_max": lim.g_ref_max,
                "g_ref_rate_max_per_s": lim.delta_g_ref_max / own.period_s,
                "setpoint_period_s": own.period_s}

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out.update(self.controller.diagnostics(), waiting_steps=self.waiting_steps, resynced_steps=self.resynced_steps,
                   slack_steps=self.slack_steps, slack_max=self.slack_max, last_status=self.last_status)
        return out


def create(cfg: Any, scenario: Any) -> MpcControllerNode:
    tick_s = cfg.base_tick_s()
    return MpcControllerNode(cfg.shared(), cfg.settings_of(NAME), tick_s)
