"""Scenario files (config/scenarios/*.yaml): which controller runs, events, overrides."""

from __future__ import annotations

from dataclasses import dataclass

from ..nodes.registry import controller_choices
from .base import SettingsError, param


@dataclass(frozen=True)
class EventSettings:
    t_s: float = param("time the event is applied", unit="s", lo=0)
    kind: str = param("what happens", unit="-", choices=("load_step", "unit_trip"))
    target: str = param("bus (load_step) or unit (unit_trip) name", unit="-")
    value_mw: float = param("load added (negative sheds load) or generation lost", unit="MW")
    fraction: float = param("unit_trip: fraction of the unit's inertia and governor lost (0 for loads)",
                            unit="-", lo=0, hi=1)


@dataclass(frozen=True)
class ScenarioSettings:
    description: str = param("one line for `vshp scenarios`", unit="-")
    duration_s: float = param("simulated time", unit="s", lo=0, lo_open=True)
    controller: str = param("turbine controller", unit="-", choices=controller_choices())
    parameters: dict[str, object] = param("parameter overrides, dotted keys", unit="-")
    events: tuple[EventSettings, ...] = param("disturbances, in time order", unit="-")

    def __post_init__(self) -> None:
        times = [e.t_s for e in self.events]
        if times != sorted(times):
            raise SettingsError("events", "events must be in time order")
        for i, e in enumerate(self.events):
            if e.kind == "unit_trip" and not 0 < e.fraction <= 1:
                raise SettingsError(f"events[{i}].fraction", "a unit_trip needs 0 < fraction <= 1")
