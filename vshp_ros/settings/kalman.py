"""Settings of the kalman_filter node (paper, Section V; docs/architecture.md §8-9)."""

from __future__ import annotations

from dataclasses import dataclass

from ..models.layout import N_HYDRAULIC
from .base import NodeSettings, SettingsError, param

#: the measurement y = [g, h_st, h, P_m] (control/kalman_model.py)
N_MEASURED = 4


@dataclass(frozen=True)
class KalmanFilterSettings(NodeSettings):
    """period_s is also its discretisation step; a stale measurement: predict only."""

    linearisation: str = param("'fixed': linearised once at the initial stationary point (the paper); "
                               "'extended': nonlinear prediction, re-linearised at the estimate (EKF)",
                               unit="-", choices=("fixed", "extended"))
    gain: str = param("'covariance': time-varying KF gain; 'steady_state': the Riccati (DARE) gain as "
                      "in the paper", unit="-", choices=("covariance", "steady_state"))
    setpoint_delay_s: float = param("time from a setpoint's stamp until the plant applies it (the plant takes "
                                    "commands at its next tick); places the g* change inside the period",
                                    unit="s", lo=0)
    substeps: int = param("RK4 substeps of the nonlinear prediction per period", unit="-", lo=1, hi=100)
    q_diag_per_s: tuple[float, ...] = param("process noise intensity (continuous time, Q_d = Q T), diagonal, "
                                            "of the hydraulic state (in the order of models/layout.py "
                                            "HYDRAULIC_STATES)", unit="pu^2/s", lo=0, lo_open=True)
    r_diag: tuple[float, ...] = param("measurement noise covariance, diagonal [g, h_st, h, P_m]",
                                      unit="pu^2", lo=0, lo_open=True)
    p0_diag: tuple[float, ...] = param("initial error covariance, diagonal, of the hydraulic state (in the "
                                       "order of models/layout.py HYDRAULIC_STATES)",
                                       unit="pu^2", lo=0, lo_open=True)

    def __post_init__(self) -> None:
        for key, n in (("q_diag_per_s", N_HYDRAULIC), ("r_diag", N_MEASURED), ("p0_diag", N_HYDRAULIC)):
            if len(getattr(self, key)) != n:
                raise SettingsError(key, f"needs {n} values, got {len(getattr(self, key))}")
