"""Scenario files (config/scenarios/*.yaml): which controller runs, events, overrides."""

from __future__ import annotations

from dataclasses import dataclass

from ..nodes.registry import controller_choices
from .base import SettingsError, param

#: longest run accepted (about 116 days of simulated time; 1e9 ticks of 10 ms): longer is a typo,
#: and an infinite or NaN duration is never meant
MAX_DURATION_S = 1e7
#: most events in one scenario: the paper's cases have one or two, a study a handful; 10^6
#: would take minutes to load and gigabytes to hold
MAX_EVENTS = 1000
#: largest load step or generation loss of one event: the two-area system has 2734 MW of load
#: and 3600 MVA of other units (Kundur, Example 12.6); a step beyond the whole system is a typo
MAX_EVENT_MW = 10_000.0


@dataclass(frozen=True)
class EventSettings:
    t_s: float = param("time the event is applied", unit="s", lo=0)
    kind: str = param("what happens", unit="-", choices=("load_step", "unit_trip"))
    target: str = param("bus (load_step) or unit (unit_trip) name", unit="-")
    value_mw: float = param("load added (negative sheds load) or generation lost", unit="MW",
                            source="Kundur two-area system: 2734 MW of load, 3600 MVA of units",
                            lo=-MAX_EVENT_MW, hi=MAX_EVENT_MW)
    fraction: float = param("unit_trip: fraction of the unit's inertia and governor lost (0 for loads)",
                            unit="-", lo=0, hi=1)


@dataclass(frozen=True)
class ScenarioSettings:
    description: str = param("one line for `vshp scenarios`", unit="-")
    duration_s: float = param("simulated time", unit="s", lo=0, lo_open=True, hi=MAX_DURATION_S)
    controller: str = param("turbine controller", unit="-", choices=controller_choices())
    parameters: dict[str, object] = param("parameter overrides, dotted keys", unit="-")
    events: tuple[EventSettings, ...] = param("disturbances, in time order", unit="-")

    def __post_init__(self) -> None:
        if len(self.events) > MAX_EVENTS:
            raise SettingsError("events", f"{len(self.events)} events; a scenario has at most {MAX_EVENTS}")
        times = [e.t_s for e in self.events]
        if times != sorted(times):
            raise SettingsError("events", "events must be in time order")
        for i, e in enumerate(self.events):
            if e.kind == "unit_trip" and not 0 < e.fraction <= 1:
                raise SettingsError(f"events[{i}].fraction", "a unit_trip needs 0 < fraction <= 1")
