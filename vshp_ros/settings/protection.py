"""Settings of the unit's protection relays (`plant_simulator.protection` in config/plant.yaml)
and of the local governor's supervision of the MPC (`pid_governor.fallback` in
config/pid_governor.yaml)."""

from __future__ import annotations

from dataclasses import dataclass

from .base import SettingsError, param


@dataclass(frozen=True)
class ProtectionSettings:
    enabled: bool = param("trip the unit when a protection value is crossed (off: no protection, as before)")
    overspeed_trip: float = param("overspeed relay: trip when omega exceeds this", lo=0, lo_open=True)
    underspeed_trip: float = param("underspeed relay: trip when omega falls below this", lo=0, lo_open=True)
    h_st_max_trip: float = param("surge tank high level: trip when h_st exceeds this (the tank's top)",
                                 lo=0, lo_open=True)
    h_st_min_trip: float = param("surge tank low level: trip when h_st falls below this (the tank's bottom)",
                                 lo=0, lo_open=True)
    emergency_closing_rate_per_s: float = param("guide vane closing rate after a trip", unit="pu/s",
                                                source="paper (the servo's 0.04 per 0.2 s)", lo=0, lo_open=True)
    record_after_trip_s: float = param("simulated time kept after a trip (the closure and the unit's response) "
                                       "before the run stops with the trip", unit="s", lo=0)

    def __post_init__(self) -> None:
        if self.underspeed_trip >= self.overspeed_trip:
            raise SettingsError("underspeed_trip", f"{self.underspeed_trip} must be below overspeed_trip "
                                f"{self.overspeed_trip}")
        if self.h_st_min_trip >= self.h_st_max_trip:
            raise SettingsError("h_st_min_trip", f"{self.h_st_min_trip} must be below h_st_max_trip "
                                f"{self.h_st_max_trip}")


@dataclass(frozen=True)
class FallbackSettings:
    enabled: bool = param("beside the MPC, take control when the MPC fails (off: pass the MPC through only, "
                          "and hold the last setpoint when it stops, as before issue 14)")
    setpoints_timeout_periods: float = param(
        "MPC setpoints (or diagnostics) older than this many MPC periods: the governor takes control",
        unit="MPC periods", lo=1)
    max_failed_solves: int = param("consecutive failed, late or stale MPC steps (MpcDiagnostics) after which "
                                   "the governor takes control", unit="steps", lo=1)
    healthy_before_return_s: float = param("the MPC must be healthy (fresh, solving) this long before the "
                                           "governor hands control back", unit="s", lo=0)
