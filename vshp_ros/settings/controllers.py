"""Settings of the vsg_controller and pid_governor nodes."""

from __future__ import annotations

from dataclasses import dataclass

from .base import SettingsError, param
from .protection import FallbackSettings


@dataclass(frozen=True)
class VsgControllerSettings:
    """The VSG law's gains are shared (`vsg` in plant.yaml) because the MPC model uses them too."""

    period_s: float = param("node period", unit="s", lo=0, lo_open=True)
    stale_after_periods: int = param("periods without new setpoints or frequency before they are stale "
                                     "(the last P_g* is then held)", unit="periods", lo=1)


@dataclass(frozen=True)
class PidGovernorSettings:
    period_s: float = param("node period", unit="s", lo=0, lo_open=True)
    stale_after_periods: int = param("periods without a new measurement before it is stale (g* is then held)",
                                     unit="periods", lo=1)
    k_p: float = param("proportional gain: g* change per pu speed error", unit="pu/pu", lo=0)
    k_i_per_s: float = param("integral gain", unit="1/s", lo=0)
    g_ref_min: float = param("lowest guide vane reference g*", source="paper, Table I", lo=0)
    g_ref_max: float = param("highest guide vane reference g*", source="paper, Table I", lo=0, lo_open=True)
    rate_max_per_s: float = param("guide vane reference rate limit, opening and closing alike", unit="pu/s",
                                  source="paper (0.04 per 0.2 s)", lo=0, lo_open=True)
    fallback: FallbackSettings  # beside the MPC: when this governor takes control (control/fallback.py)

    def __post_init__(self) -> None:
        if self.g_ref_min >= self.g_ref_max:
            raise SettingsError("g_ref_min", f"{self.g_ref_min} must be below g_ref_max {self.g_ref_max}")
