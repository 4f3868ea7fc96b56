"""Settings of the vsg_controller and pid_governor nodes."""

from __future__ import annotations

from dataclasses import dataclass

from .base import NodeSettings, SettingsError, param
from .protection import FallbackSettings


@dataclass(frozen=True)
class VsgControllerSettings(NodeSettings):
    """The VSG law's gains are shared (`vsg` in plant.yaml) because the MPC model uses them too.
    Stale setpoints or frequency: the last P_g* is held."""


@dataclass(frozen=True)
class PidGovernorSettings(NodeSettings):
    """A stale measurement: g* is held."""

    k_p: float = param("proportional gain: g* change per pu speed error", unit="pu/pu",
                       source="1/R_T (Kundur); bounds: R_T down to 0.001", lo=0, hi=1000)
    k_i_per_s: float = param("integral gain", unit="1/s", source="K_p/T_R (Kundur); bounds: at most 1000 1/s",
                             lo=0, hi=1000)
    g_ref_min: float = param("lowest guide vane reference g*", source="paper, Table I", lo=0, hi=2)
    g_ref_max: float = param("highest guide vane reference g*", source="paper, Table I; bounds: a guide vane "
                             "opens at most to 2 pu of rated (nodes/plausibility.py)", lo=0, lo_open=True, hi=2)
    rate_max_per_s: float = param("guide vane reference rate limit, opening and closing alike", unit="pu/s",
                                  source="paper (0.04 per 0.2 s); bounds: at most full stroke in 0.1 s",
                                  lo=0, lo_open=True, hi=10)
    fallback: FallbackSettings  # beside the MPC: when this governor takes control (control/fallback.py)

    def __post_init__(self) -> None:
        if self.g_ref_min >= self.g_ref_max:
            raise SettingsError("g_ref_min", f"{self.g_ref_min} must be below g_ref_max {self.g_ref_max}")
