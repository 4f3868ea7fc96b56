"""plant_simulator: the VSHP plant and the grid, the time master of the loop.

At tick k it integrates [t_(k-1), t_k) holding the newest commands (zero-order hold), applies
the scenario's events due by t_k, and publishes /clock and the plant topics stamped t_k.

The plant guards its actuators as a real servo and converter do, whatever arrives: the applied
g* stays within the servo's end stops and rate limit (models/servo.py, `plant.servo` in
config/plant.yaml), the converter's power command and P_g* within [p_min, p_max]. What it
applies is in PlantState (g_ref, p_g_ref, p_g_cmd).

After a stall (the process stopped, or a realtime step late by more than a tick) it catches
up tick by tick: the gap is integrated in steps of one tick with the commands held, events
applied when due, so no integration step is ever longer than a tick; each catch-up is logged
and counted (`catch_ups`, `caught_up_ticks` in the node's diagnostics).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .. import messages as m
from ..errors import InputError, NumericalInstability
from ..models.converter import clip_command
from ..models.layout import HYDRAULIC_STATES, N_HYDRAULIC
from ..models.plant import ANGLE, DELTA_F, H_ST, N_PLANT, OMEGA, STATE_NAMES, G, PlantModel, Q
from ..models.protection import ProtectionTrip, Trip, check_physical, check_trip, closing_reference
from ..models.servo import ServoReferenceGuard
from ..models.timebase import TIME_TOL_S
from ..settings.nodes import PlantSimulatorSettings
from ..settings.plant import SharedSettings
from ..settings.scenario import EventSettings
from .base import (
    CLOCK,
    EVENTS,
    MEASUREMENT,
    PROTECTION,
    SETPOINTS,
    STATE,
    VOLTAGE,
    VSG_COMMAND,
    Node,
    Port,
)
from .plausibility import plausible

NAME = "plant_simulator"
log = logging.getLogger("vshp_ros")


def period_ticks(period_s: float, tick_s: float) -> int:
    """A node period as a whole number of base ticks (docs/architecture.md §2)."""
    n = round(period_s / tick_s)
    if n < 1 or abs(n * tick_s - period_s) > TIME_TOL_S:
        raise InputError(f"period {period_s} s is not a whole multiple of the {tick_s} s tick")
    return n


GOVERNOR_STATE_NAMES = ("z", "gate", "w")  # models/grid.py governor_rates: lead-lag, gate, water column


def state_name(model: PlantModel, i: int) -> str:
    """The name of state x[i]: a plant state, or `grid.<unit>.<governor state>`."""
    if i < N_PLANT:
        return STATE_NAMES[i]
    unit, k = divmod(i - N_PLANT, len(GOVERNOR_STATE_NAMES))
    return f"grid.{model.network.units[unit].name}.{GOVERNOR_STATE_NAMES[k]}"


def check_finite(model: PlantModel, t: float, x: Sequence[float], p_g: float) -> None:
    """Stop a numerically unstable run at the first non-finite state (both transports call it
    through PlantSimulator.step): raises NumericalInstability naming the state and the time."""
    if all(map(math.isfinite, x)) and math.isfinite(p_g):  # the common case, without a loop in Python
        return
    for i, v in enumerate(x):
        if not math.isfinite(v):
            raise NumericalInstability(state_name(model, i), t, v)
    if not math.isfinite(p_g):
        raise NumericalInstability("p_g", t, p_g)


class PlantSimulator(Node):
    name = NAME
    #: the shared (`/**`) parameter groups its model reads (the plant and the grid it simulates)
    shared_groups = ("plant", "grid", "tso")
    inputs = (
        Port(SETPOINTS, m.SETPOINTS, limits=plausible("g_ref", "p_g_ref")),
        Port(VSG_COMMAND, m.CONVERTER_COMMAND, limits=plausible("p_g_cmd")),
    )
    outputs = (
        Port(CLOCK, m.CLOCK, qos="clock"),
        Port(MEASUREMENT, m.PLANT_MEASUREMENT),
        Port(VOLTAGE, m.VOLTAGE_PHASOR),
        Port(STATE, m.PLANT_STATE),
        Port(EVENTS, m.GRID_EVENT, qos="latched"),
        Port(PROTECTION, m.CONTROL_EVENT, qos="latched"),
    )

    def __init__(self, shared: SharedSettings, own: PlantSimulatorSettings,
                 events: Sequence[EventSettings] = ()):
        super().__init__()
        self.shared, self.own = shared, own
        self.tick_s = own.period_s
        self.period_ticks = 1
        self.stale_after_s = own.stale_after_periods * own.period_s
        self.model = PlantModel(shared)
        self.x, self.p_g = self.model.stationary_state()
        servo = shared.plant.servo
        self.servo = ServoReferenceGuard(servo.g_ref_min, servo.g_ref_max, servo.rate_max_per_s,
                                         servo.rate_window_s, self.x[G])
        self.g_ref_wanted = self.x[G]  # the newest g* request
        self.g_ref = self.servo.g_ref  # the g* the servo applies
        self.p_g_cmd = self.p_g
        self.p_g_ref = self.p_g
        self.p_g_clipped = 0  # commands (P_g* or the VSG's) outside the converter limits
        self._last_cmd_ns: int | None = None
        self.held_command_steps = 0  # steps without a newer converter command
        self.catch_ups = 0
        self.caught_up_ticks = 0
        self.longest_catch_up_s = 0.0
        self.pending = list(events)
        for e in self.pending:
            if e.kind == "unit_trip":
                self.model.network.unit(e.target)  # unknown unit: fail before the run
        self.t_last: float | None = None
        self.rng = np.random.default_rng(own.noise.seed)
        self.protection = own.protection
        self.trip: Trip | None = None  # latched once a relay picks up
        self._g_at_trip = 0.0
        self._trip_msgs: list[Any] = []
        self.extremes = {k: [math.inf, -math.inf] for k in ("omega", "h_st", "p_g")}  # over the run, for reports
        #: (x, P_g, g*, dx/dt) of the newest `publish`: the next integration's first slope when it
        #: starts from that very point (publish ends a step, after its grid events: the next
        #: integration starts on the same grid); None once used
        self._slope: tuple[list[float], float, float, list[float]] | None = None

    def _apply_commands(self, inputs: Mapping[str, Any]) -> None:
        """Apply every fresh command; hold only the stale ones (a stale setpoint is not trusted
        as new, but the VSG's fresh converter command still is, and the reverse)."""
        sp, cmd = inputs.get(SETPOINTS), inputs.get(VSG_COMMAND)
        if self.trip is not None:  # tripped: the converter is open, the vane closes; commands are ignored
            self.p_g_cmd = self.p_g_ref = 0.0
            return
        if SETPOINTS in self.stale:
            sp = None
        if VSG_COMMAND in self.stale:
            cmd = None
        c = self.shared.plant.converter
        if sp is not None:
            self.g_ref_wanted = sp.g_ref
            self.p_g_ref = clip_command(sp.p_g_ref, c.p_min, c.p_max)
            self.p_g_clipped += self.p_g_ref != sp.p_g_ref
        if cmd is not None:
            ns = m.stamp_ns(cmd)
            if self._last_cmd_ns is not None and ns <= self._last_cmd_ns:
                self.held_command_steps += 1
            self._last_cmd_ns = ns
            self.p_g_cmd = clip_command(cmd.p_g_cmd, c.p_min, c.p_max)
            self.p_g_clipped += self.p_g_cmd != cmd.p_g_cmd

    def _apply_events(self, t: float) -> list[Any]:
        fired = []
        net = self.model.network
        while self.pending and self.pending[0].t_s <= t + TIME_TOL_S:
            e = self.pending.pop(0)
            if e.kind == "load_step":
                net.add_load(e.value_mw)
            else:
                net.trip(e.target, e.value_mw, e.fraction)
            h_grid = net.h_sys() * self.shared.grid.s_sys_mva / self.shared.plant.rating.s_v_mva
            fired.append(m.make(m.GRID_EVENT, t, kind=e.kind, target=e.target, value=e.value_mw,
                                fraction=e.fraction, h_grid=h_grid))
        return fired

    def step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # check_finite says it once, clearly
                return self._step(t, inputs)
        except (OverflowError, ZeroDivisionError, FloatingPointError) as err:  # the step before was finite
            worst = max(range(len(self.x)), key=lambda i: abs(self.x[i]))
            self._raise_tripped(t, err)
            raise NumericalInstability(state_name(self.model, worst), t, float("inf")) from err
        except NumericalInstability as err:  # after a trip the trip is what the run failed of
            self._raise_tripped(t, err)
            raise

    def _raise_tripped(self, t: float, err: BaseException) -> None:
        if self.trip is not None:
            raise ProtectionTrip(self.trip, t, f" (then: {err})") from err

    def _servo(self, t: float) -> float:
        """The g* applied from t on: the servo's guard on the newest request, or after a trip the
        emergency closure down to the closed end stop."""
        if self.trip is None:
            return self.servo.apply(t, self.g_ref_wanted)
        # the closure is the same servomotor: its guard (end stops, rate window) holds across the trip
        return self.servo.apply(t, closing_reference(self._g_at_trip, t - self.trip.t,
                                                     self.protection.emergency_closing_rate_per_s,
                                                     self.shared.plant.servo.g_ref_min))

    def _protect(self, t: float) -> None:
        """Protection at the state just reached at t: a non-physical state stops the run; a relay
        picking up latches the trip (converter tripped, the vane closing) and publishes it; the
        run stops record_after_trip_s later naming the trip."""
        x = self.x
        check_physical(t, x[OMEGA], x[G], x[H_ST])
        for key, v in (("omega", x[OMEGA]), ("h_st", x[H_ST]), ("p_g", self.p_g)):
            ex = self.extremes[key]
            ex[0], ex[1] = min(ex[0], v), max(ex[1], v)
        prot = self.protection
        if self.trip is None and prot.enabled:
            hit = check_trip(t, x[OMEGA], x[H_ST], prot)
            if hit is not None:
                relay, value, limit = hit
                state = dict(omega=x[OMEGA], h_st=x[H_ST], g=x[G], q=x[Q], p_g=self.p_g, g_ref=self.g_ref,
                             p_g_cmd=self.p_g_cmd, delta_f=x[DELTA_F])
                self.trip = Trip(relay, t, value, limit, state)
                self._g_at_trip = self.g_ref
                self.p_g_cmd = self.p_g_ref = 0.0
                log.error("%s: %s; closing the guide vane at %.3g pu/s, converter tripped", self.name,
                          self.trip.describe(), prot.emergency_closing_rate_per_s)
                self._trip_msgs.append(m.make(m.CONTROL_EVENT, t, kind="trip", reason=relay,
                                              detail=self.trip.describe(), value=value, limit=limit,
                                              g_ref=self.g_ref, p_g_ref=0.0))
        if self.trip is not None and t >= self.trip.t + prot.record_after_trip_s - TIME_TOL_S:
            raise ProtectionTrip(self.trip, t)

    def _step(self, t: float, inputs: Mapping[str, Any]) -> dict[str, Any]:
        fired: list[Any] = []
        if self.t_last is not None:
            gap = t - self.t_last
            n = max(1, round(gap / self.tick_s))
            if n > 1:
                self._log_catch_up(t, gap, n)
            h = gap / n
            for j in range(1, n + 1):  # never an integration step longer than a tick
                x, p_g = self.model.advance(self.x, self.p_g, self.g_ref, self.p_g_cmd, h, self.own.substeps,
                                            self._first_slope())
                check_finite(self.model, self.t_last + j * h, x, p_g)
                self.x, self.p_g = x, p_g
                t_j = self.t_last + j * h
                self._protect(t_j)
                if j < n:  # inside the gap: events when due, the servo on its held request
                    fired += self._apply_events(t_j)
                    self.g_ref = self._servo(t_j)
        else:
            self._protect(t)
        self.t_last = t
        fired += self._apply_events(t)
        self._apply_commands(inputs)
        self.g_ref = self._servo(t)
        out = self.publish(t, fired)
        if self._trip_msgs:
            out[PROTECTION], self._trip_msgs = self._trip_msgs, []
        return out

    def _first_slope(self) -> list[float] | None:
        """dx/dt at the state the integration starts from, if `publish` computed it there."""
        slope, self._slope = self._slope, None
        if slope is not None and slope[0] is self.x and slope[1] == self.p_g and slope[2] == self.g_ref:
            return slope[3]
        return None

    def _log_catch_up(self, t: float, gap: float, n: int) -> None:
        self.catch_ups += 1
        self.caught_up_ticks += n - 1
        self.longest_catch_up_s = max(self.longest_catch_up_s, gap)
        log.warning("%s: %.3f s since the last step (stalled or late): integrated %d ticks with the "
                    "commands held, up to t = %.3f s (%d catch-ups, %d ticks so far)",
                    self.name, gap, n, t, self.catch_ups, self.caught_up_ticks)

    def hard_limits(self) -> dict[str, float]:
        return self.hard_limits_of(self.shared, self.own)

    @classmethod
    def hard_limits_of(cls, shared: SharedSettings, own: Any, run: tuple[str, ...] = ()) -> dict[str, float]:
        """The limits the plant enforces on what it applies, for the run's `applied` violations."""
        servo = shared.plant.servo
        return {"servo_g_ref_min": servo.g_ref_min, "servo_g_ref_max": servo.g_ref_max,
                "servo_rate_max_per_s": servo.rate_max_per_s, "servo_rate_window_s": servo.rate_window_s}

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out.update(catch_ups=self.catch_ups, caught_up_ticks=self.caught_up_ticks,
                   longest_catch_up_s=self.longest_catch_up_s, held_command_steps=self.held_command_steps,
                   servo_range_limited=self.servo.range_limited, servo_rate_limited=self.servo.rate_limited,
                   converter_clipped=self.p_g_clipped,
                   extremes={k: {"min": v[0], "max": v[1]} for k, v in self.extremes.items()},
                   protection_trip=None if self.trip is None else {
                       "relay": self.trip.relay, "t": self.trip.t, "value": self.trip.value,
                       "limit": self.trip.limit, "state": self.trip.state})
        return out

    def publish(self, t: float, fired: list[Any]) -> dict[str, Any]:
        x, p = self.x, self.shared.plant
        dx, out = self.model.rates(x, self.p_g, self.g_ref)
        self._slope = (x, self.p_g, self.g_ref, dx)
        meas = dict(g=x[G], h_st=x[H_ST], h=out.h, p_m=out.p_m, omega=x[OMEGA], p_g=self.p_g)
        noise = self.own.noise
        if noise.enabled:
            for key in meas:
                std = getattr(noise, key)
                if std > 0:
                    meas[key] += float(self.rng.normal(0.0, std))
        net = self.model.network
        s_sys, s_v = self.shared.grid.s_sys_mva, p.rating.s_v_mva
        outputs: dict[str, Any] = {
            CLOCK: m.clock(t),
            MEASUREMENT: m.maker(m.PLANT_MEASUREMENT)(t, **meas),
            VOLTAGE: m.maker(m.VOLTAGE_PHASOR)(t, magnitude=1.0, angle=math.remainder(x[ANGLE], 2 * math.pi)),
            STATE: m.maker(m.PLANT_STATE)(
                t, **dict(zip(HYDRAULIC_STATES, x[:N_HYDRAULIC], strict=True)),  # x's first
                delta_f=x[DELTA_F], rocof=out.rocof, g_ref=self.g_ref,
                omega_ref=out.omega_ref, p_g_cmd=self.p_g_cmd, p_g_ref=self.p_g_ref,
                p_load=net.dp_load * s_sys / s_v, p_units=out.dp_units * s_sys / s_v,
                h_grid=net.h_sys() * s_sys / s_v, angle=x[ANGLE], h=out.h, p_m=out.p_m, omega=x[OMEGA],
                p_g=self.p_g,
            ),
        }
        if fired:
            outputs[EVENTS] = fired
        return outputs


def create(cfg: Any, scenario: Any) -> PlantSimulator:
    return PlantSimulator(cfg.shared(), cfg.settings_of(NAME), scenario.events)
