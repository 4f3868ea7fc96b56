"""The Kalman filter's view of the shared hydraulic model (models.hydraulics, eqs. (1)-(3)):
x = [g, q, q_hr, h_st], u = [g*, omega], and the measurement y = [g, h_st, h, P_m] with its
Jacobians. Prediction, state Jacobians and discretisation are the shared ones
(models.hydraulics.integrate, models.hydraulics.jacobians, control.discretise.zoh)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models import hydraulics as hyd
from ..settings.plant import PlantSettings

G, Q, Q_HR, H_ST = hyd.G, hyd.Q, hyd.Q_HR, hyd.H_ST
G_REF, OMEGA = hyd.G_REF, hyd.OMEGA
STATES = hyd.STATES
#: the measured outputs: which state each of the first two is
MEASURED_STATES = (G, H_ST)


def outputs(x: np.ndarray, u: np.ndarray, p: PlantSettings) -> np.ndarray:
    """y = [g, h_st, h, P_m]: eq. (2) for h, eq. (3) for P_m."""
    return np.array([x[G], x[H_ST], hyd.head(x, p), hyd.power(x, u[OMEGA], p)])


@dataclass(frozen=True)
class Linearisation:
    a: np.ndarray  # d(dx/dt)/dx, 4x4
    b: np.ndarray  # d(dx/dt)/du, 4x2
    c: np.ndarray  # dy/dx, 4x4
    d: np.ndarray  # dy/du, 4x2


def jacobians(x: np.ndarray, u: np.ndarray, p: PlantSettings) -> Linearisation:
    """A, B of models.hydraulics.jacobians at (x, u) and the measurement's C = dy/dx, D = dy/du.

    Parameters
    ----------
    x : numpy.ndarray, shape (4,)
        [g, q, q_hr, h_st] (pu), g > 0.
    u : numpy.ndarray, shape (2,)
        [g*, omega] (pu).
    p : PlantSettings

    Returns
    -------
    Linearisation
    """
    a, b = hyd.state_jacobians(x, u, p)
    dh_dx, dpm_dx, dpm_domega = hyd.output_jacobians(x, u, p)
    d = np.zeros((4, len(hyd.INPUTS)))
    d[3, OMEGA] = dpm_domega
    return Linearisation(a=a, b=b, c=_measurement_matrix(dh_dx, dpm_dx), d=d)


def measurement(x: np.ndarray, u: np.ndarray, p: PlantSettings) -> tuple[np.ndarray, np.ndarray]:
    """(y, C) at (x, u): `outputs` and `jacobians`' C, what the extended filter's update needs
    (without A, B and D), in one pass (models.hydraulics.outputs_and_slopes)."""
    h, p_m, dh_dx, dpm_dx, _ = hyd.outputs_and_slopes(x, u[OMEGA], p)
    return np.array([x[G], x[H_ST], h, p_m]), _measurement_matrix(dh_dx, dpm_dx)


def _measured_rows() -> np.ndarray:
    c = np.zeros((4, hyd.N_STATES))
    for row, state in enumerate(MEASURED_STATES):
        c[row, state] = 1.0
    return c


_MEASURED_ROWS = _measured_rows()  # C's rows of the directly measured states; rows 2, 3 are filled per point


def _measurement_matrix(dh_dx: np.ndarray, dpm_dx: np.ndarray) -> np.ndarray:
    """C = dy/dx, rows g, h_st, h, P_m."""
    c = _MEASURED_ROWS.copy()
    c[2], c[3] = dh_dx, dpm_dx
    return c
