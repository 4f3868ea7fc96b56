"""pid_governor: the unit's PI guide vane governor on omega - omega*(P_g).

Two roles (docs/architecture.md §10):

- `controller: pid`, the paper's comparison turbine controller (replaces mpc_controller): the
  PI law alone, P_g* held at P_g0, on /vshp/setpoints with source "pid".
- `controller: mpc`, the unit's local governor beside the MPC, as in a governor cabinet: it
  always runs and owns the applied setpoint /vshp/setpoints. While the MPC is healthy it passes
  the MPC's request (/vshp/mpc/setpoints) through (source "mpc") and its integrator tracks the
  applied g*; when the MPC's setpoints or diagnostics are stale past the timeout, or after N
  consecutive failed or late MPC steps, its own PI takes control (source "fallback", P_g* held
  at the applied value) until the MPC has been healthy for the configured time (control/
  fallback.py). Every transfer is a ControlEvent on /vshp/governor/events, counted in its
  diagnostics; the applied g* keeps the rate limit across every switch.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from .. import messages as m
from ..control.fallback import FALLBACK, MPC, AppliedRateGuard, Supervisor, Transfer
from ..control.pid_governor import PidGovernor
from ..models.optimal_speed import optimal_speed
from ..models.steady_state import hydraulic_steady_state
from ..settings.controllers import PidGovernorSettings
from ..settings.plant import SharedSettings
from .base import GOVERNOR_EVENTS, MEASUREMENT, MPC_DIAGNOSTICS, MPC_SETPOINTS, SETPOINTS, Node, Port
from .plant_simulator import period_ticks
from .plausibility import plausible

NAME = "pid_governor"
log = logging.getLogger("vshp_ros")


class PidGovernorNode(Node):
    name = NAME
    #: the shared (`/**`) parameter groups its model reads (the steady state g_0,
    #: omega*(P_g) and the servo's rate window)
    shared_groups = ("plant",)
    inputs = (Port(MEASUREMENT, m.PLANT_MEASUREMENT, limits=plausible("omega", "p_g")),)
    outputs = (Port(SETPOINTS, m.SETPOINTS),)
    required_inputs = (MEASUREMENT,)  # the MPC's topics are watched by the supervisor, with its timeout

    #: beside the MPC: its request and diagnostics in, the transfers out
    supervisor_inputs = (Port(MPC_SETPOINTS, m.SETPOINTS, limits=plausible("g_ref", "p_g_ref")),
                         Port(MPC_DIAGNOSTICS, m.MPC_DIAGNOSTICS))
    supervisor_outputs = (Port(GOVERNOR_EVENTS, m.CONTROL_EVENT, qos="latched"),)
    #: the PI law's own gains and limits: no other node's model uses them
    live_parameters = ("k_p", "k_i_per_s", "g_ref_min", "g_ref_max", "rate_max_per_s")

    @classmethod
    def declared_ports(cls, settings: Any = None, scenario: Any = None) -> tuple[tuple[Port, ...], tuple[Port, ...]]:
        """With `controller: mpc` the governor also reads the MPC's request and diagnostics and
        publishes its transfers."""
        if getattr(scenario, "controller", None) == "mpc":
            return (*cls.inputs, *cls.supervisor_inputs), (*cls.outputs, *cls.supervisor_outputs)
        return cls.inputs, cls.outputs

    def __init__(self, shared: SharedSettings, own: PidGovernorSettings, tick_s: float,
                 mpc_period_s: float | None = None):
        self.supervising = mpc_period_s is not None
        if self.supervising:
            self.inputs = (*type(self).inputs, *self.supervisor_inputs)
            self.outputs = (*type(self).outputs, *self.supervisor_outputs)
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
        fb = own.fallback
        self.timeout_s = fb.setpoints_timeout_periods * (mpc_period_s or own.period_s)
        self.supervisor = Supervisor(self.timeout_s, fb.max_failed_solves, fb.healthy_before_return_s,
                                     enabled=fb.enabled)
        # the g* rate limit held across every switch: the servo's (Table I)
        self.guard = AppliedRateGuard(plant.servo.rate_max_per_s, plant.servo.rate_window_s)
        self._applied: tuple[float, float, float] | None = None  # (t, g*, P_g*) last applied

    def apply_settings(self, own: PidGovernorSettings) -> None:
        """New gains and limits from the next PI step on (the integral and g* are kept)."""
        self.own = own
        gov = self.governor
        gov.k_p, gov.k_i = own.k_p, own.k_i_per_s
        gov.g_min, gov.g_max, gov.rate_max = own.g_ref_min, own.g_ref_max, own.rate_max_per_s

    @property
    def in_control(self) -> str:
        """"mpc" (passing the MPC through), "fallback" (own PI) or "pid" (the baseline)."""
        return self.supervisor.mode if self.supervising else "pid"

    def _pi(self, meas: Any) -> bool:
        """One PI step on a newer measurement (True), or hold (False)."""
        ns = m.stamp_ns(meas) if meas is not None else None
        last = self._last_meas_ns
        if meas is None or self.stale or (last is not None and ns <= last):  # no newer speed: hold g*
            self.held_steps += meas is not None
            return False
        dt = None if last is None else (ns - last) * 1e-9  # elapsed time between the samples used
        self._last_meas_ns = ns
        out = self.governor.step(meas.omega, optimal_speed(meas.p_g, self.speed_curve), dt)
        self.rate_limited_steps += out.rate_limited
        self.range_limited_steps += out.range_limited
        return True

    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        meas = inputs[MEASUREMENT]
        if not self.supervising:
            self._pi(meas)
            return {SETPOINTS: m.maker(m.SETPOINTS)(t, p_g_ref=self.p_g_ref, g_ref=self.governor.g_ref, source="pid")}
        return self._supervise(t, meas, inputs[MPC_SETPOINTS], inputs[MPC_DIAGNOSTICS])

    # -- beside the MPC ------------------------------------------------------------------------
    def _supervise(self, t: float, meas: Any, request: Any, diag: Any) -> dict[str, Any]:
        sup = self.supervisor
        if diag is not None:
            sup.diagnostics(m.stamp_ns(diag), diag.status)
        sp_s = m.stamp_ns(request) * 1e-9 if request is not None else None
        diag_s = m.stamp_ns(diag) * 1e-9 if diag is not None else None
        transfer = sup.update(t, sp_s, diag_s)
        out: dict[str, Any] = {}
        if transfer is not None:
            out[GOVERNOR_EVENTS] = self._event(transfer)
        if sup.mode == MPC:
            # the applied setpoint every period (the sync transports are owed one each period): the
            # MPC's newest request, re-sent unchanged until the next one
            fresh = request is not None and (sup.enabled or t - m.stamp_ns(request) * 1e-9 <= self.timeout_s + 1e-9)
            if fresh:  # (without the fallback a stopped MPC's request goes stale: the plant holds it)
                out[SETPOINTS] = self._apply(t, request.g_ref, request.p_g_ref, MPC)
            self._track(meas)
            return out
        # the governor in control: its own PI from the applied g*, P_g* held where it was
        if transfer is not None:
            self._track(meas)  # the integrator starts from the applied g* at this very step
        self._pi(meas)
        p_g_ref = self._applied[2] if self._applied is not None else self.p_g_ref
        out[SETPOINTS] = self._apply(t, self.governor.g_ref, p_g_ref, FALLBACK)
        return out

    def _apply(self, t: float, g_wanted: float, p_g_ref: float, source: str) -> Any:
        """The applied setpoint, its g* within the rate limit of the previous applied g*."""
        g = self.guard.apply(t, g_wanted)
        self._applied = (t, g, p_g_ref)
        if source == FALLBACK:
            self.governor.g_ref = g  # what was applied is what the PI moves on from
        return m.maker(m.SETPOINTS)(t, p_g_ref=p_g_ref, g_ref=g, source=source)

    def _track(self, meas: Any) -> None:
        """Bumpless: the PI follows the applied g* while the MPC is in control."""
        if self._applied is None or meas is None:
            return
        self.governor.track(self._applied[1], meas.omega, optimal_speed(meas.p_g, self.speed_curve))
        if not self.stale:
            self._last_meas_ns = max(self._last_meas_ns or 0, m.stamp_ns(meas))

    def _event(self, tr: Transfer) -> Any:
        text = tr.describe()
        if tr.to == FALLBACK:
            log.error("%s: %s", self.name, text)
        else:
            log.warning("%s: %s", self.name, text)
        g, p = self._applied[1:] if self._applied is not None else (self.governor.g_ref, self.p_g_ref)
        return m.make(m.CONTROL_EVENT, tr.t, kind=f"to_{tr.to}", reason=tr.reason, detail=text, value=tr.value,
                      limit=tr.limit, g_ref=g, p_g_ref=p)

    def hard_limits(self) -> dict[str, float]:
        return self.hard_limits_of(None, self.own, ("mpc_controller",) if self.supervising else ())

    @classmethod
    def hard_limits_of(cls, shared: Any, own: PidGovernorSettings, run: tuple[str, ...] = ()) -> dict[str, float]:
        """The g* limits this controller promises, for the run's violation check (beside the
        MPC, in a run with `mpc_controller`, the MPC's period stays the setpoint period; the
        limits are the same)."""
        limits = {"g_ref_min": own.g_ref_min, "g_ref_max": own.g_ref_max,
                  "g_ref_rate_max_per_s": own.rate_max_per_s}
        if "mpc_controller" not in run:
            limits["setpoint_period_s"] = own.period_s
        return limits

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out.update(rate_limited_steps=self.rate_limited_steps, range_limited_steps=self.range_limited_steps,
                   held_steps=self.held_steps, k_p=self.own.k_p, k_i_per_s=self.own.k_i_per_s)
        if self.supervising:
            sup = self.supervisor
            out["fallback"] = {
                "in_control_at_end": sup.mode,
                "transfers": len(sup.transfers),
                "to_fallback": sum(tr.to == FALLBACK for tr in sup.transfers),
                "time_in_fallback_s": sup.t_fallback_s,
                "timeout_s": self.timeout_s,
                "events": [{"t": tr.t, "to": tr.to, "reason": tr.reason, "value": tr.value, "limit": tr.limit}
                           for tr in sup.transfers],
                "rate_limited": self.guard.limited,
            }
        return out


def create(cfg: Any, scenario: Any) -> PidGovernorNode:
    tick_s = cfg.base_tick_s()
    mpc_period = None
    if getattr(scenario, "controller", "pid") == "mpc":
        mpc_period = cfg.settings_of("mpc_controller").period_s
    return PidGovernorNode(cfg.shared(), cfg.settings_of(NAME), tick_s, mpc_period)
