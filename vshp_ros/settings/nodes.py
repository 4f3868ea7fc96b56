"""Settings of the plant simulator node (its own ros__parameters section)."""

from __future__ import annotations

from dataclasses import dataclass

from .base import NodeSettings, param
from .protection import ProtectionSettings


@dataclass(frozen=True)
class NoiseSettings:
    enabled: bool = param("add seeded Gaussian noise to PlantMeasurement")
    seed: int = param("random seed of the sensor noise", unit="-", lo=0)
    g: float = param("noise standard deviation of g", lo=0)
    h_st: float = param("noise standard deviation of h_st", lo=0)
    h: float = param("noise standard deviation of h", lo=0)
    p_m: float = param("noise standard deviation of P_m", lo=0)
    omega: float = param("noise standard deviation of omega", lo=0)
    p_g: float = param("noise standard deviation of P_g", lo=0)


@dataclass(frozen=True)
class PlantSimulatorSettings(NodeSettings):
    """period_s is the base tick T_b (the simulation tick); stale commands are counted."""

    substeps: int = param("RK4 substeps per tick", unit="-", lo=1, hi=1000)
    noise: NoiseSettings
    protection: ProtectionSettings  # the unit's protection relays (models/protection.py)
