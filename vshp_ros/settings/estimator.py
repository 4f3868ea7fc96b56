"""Settings of the pll_estimator node: the type-2 PLL and the power balance of eq. (7)."""

from __future__ import annotations

from dataclasses import dataclass

from .base import NodeSettings, param


@dataclass(frozen=True)
class PllSettings:
    bandwidth_rad_s: float = param("natural frequency w_n of the type-2 loop", unit="rad/s", lo=0, lo_open=True)
    damping: float = param("damping ratio zeta of the type-2 loop", unit="-", lo=0, lo_open=True, hi=5)


@dataclass(frozen=True)
class PowerBalanceSettings:
    omega_f_rad_s: float = param("low-pass filter of delta_f in eq. (7), w_f", unit="rad/s", source="paper",
                                 lo=0, lo_open=True)
    omega_fdot_rad_s: float = param("low-pass filter of the ROCOF in eq. (7), w_fdot", unit="rad/s",
                                    source="paper", lo=0, lo_open=True)
    h_grid_from_events: bool = param("take the new grid inertia from each GridEvent (the TSO's update)",
                                     unit="-", source="paper, Section III-F")


@dataclass(frozen=True)
class PllEstimatorSettings(NodeSettings):
    """A stale voltage or measurement is reported."""

    pll: PllSettings
    power_balance: PowerBalanceSettings
