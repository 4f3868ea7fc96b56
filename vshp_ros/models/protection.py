"""The unit's protection relays: overspeed, underspeed and the surge tank's level (issue 14).

A relay compares the unit's true state with its trip value each tick, instantaneously (no
definite-time delay: the trip values sit well outside every transient of normal operation,
see config/plant.yaml). A trip is latched: the plant then closes the guide vane at the
emergency closing rate and trips the converter (P_g -> 0), as a real unit does, and the run
fails naming the trip. A state no plant can have (omega <= 0, a negative opening, flow or
head) is not a trip but a broken simulation: it stops the run as a non-finite state does.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import NumericalInstability, RunError


@dataclass(frozen=True)
class Trip:
    """A latched protection trip: which relay, when, the value against its trip value, and
    the unit's state at that moment."""

    relay: str  # "overspeed" | "underspeed" | "surge_tank_high" | "surge_tank_low"
    t: float
    value: float
    limit: float
    state: dict[str, float]

    def describe(self) -> str:
        sign = ">" if self.relay in ("overspeed", "surge_tank_high") else "<"
        quantity = "omega" if "speed" in self.relay else "h_st"
        state = ", ".join(f"{k} = {v:.4g}" for k, v in self.state.items())
        return (f"protection trip: {self.relay} ({quantity} = {self.value:.4f} {sign} {self.limit:g}) at "
                f"t = {self.t:.3f} s; state at the trip: {state}")


class ProtectionTrip(RunError):
    """The unit tripped: the run fails (exit 1) naming the relay, the time and the state."""

    def __init__(self, trip: Trip, t_stop: float, note: str = ""):
        self.trip, self.t_stop = trip, t_stop
        super().__init__(f"{trip.describe()}; guide vane closed and converter tripped, run stopped at "
                         f"t = {t_stop:.3f} s{note}")


class NonPhysicalState(NumericalInstability):
    """A plant state outside what any plant can have (e.g. omega <= 0)."""

    def __init__(self, state: str, t: float, value: float, why: str):
        super().__init__(state, t, value)
        self.args = (f"the plant state '{state}' became {value:.6g} at t = {t:.3f} s ({why}): a non-physical "
                     "state, the simulation is no longer a plant",)

    def __str__(self) -> str:
        return self.args[0]


def check_physical(t: float, omega: float, g: float, h_st: float) -> None:
    """Raise NonPhysicalState for a state no plant can have: omega <= 0 (the turbine's speed
    in generation), a negative guide vane opening, a negative surge tank head."""
    if omega <= 0.0:
        raise NonPhysicalState("omega", t, omega, "the rotor stands or turns backwards")
    if g < 0.0:
        raise NonPhysicalState("g", t, g, "a guide vane opening below closed")
    if h_st < 0.0:
        raise NonPhysicalState("h_st", t, h_st, "a surge tank level below the tunnel")


def check_trip(t: float, omega: float, h_st: float, s: object) -> tuple[str, float, float] | None:
    """The first relay that picks up at this state, as (relay, value, trip value), or None.
    `s` is a settings.protection.ProtectionSettings."""
    if omega > s.overspeed_trip:
        return "overspeed", omega, s.overspeed_trip
    if omega < s.underspeed_trip:
        return "underspeed", omega, s.underspeed_trip
    if h_st > s.h_st_max_trip:
        return "surge_tank_high", h_st, s.h_st_max_trip
    if h_st < s.h_st_min_trip:
        return "surge_tank_low", h_st, s.h_st_min_trip
    return None


def closing_reference(g_at_trip: float, t_since_trip: float, rate_per_s: float, g_closed: float) -> float:
    """The guide vane reference after a trip: a ramp from the opening at the trip down to the
    closed end stop at the emergency closing rate."""
    return max(g_closed, g_at_trip - rate_per_s * max(0.0, t_since_trip))
