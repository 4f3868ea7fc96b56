"""Discretisation of the linearised models, shared by the Kalman filter and the MPC:
x_{t+1} - x_s = A_d (x_t - x_s) + B_d (u_t - u_s) + c_d for dx/dt = A (x - x_s) + B (u - u_s) + c
with u held over each step."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg import expm

Discrete = tuple[np.ndarray, np.ndarray, np.ndarray | None]


def zoh(a: np.ndarray, b: np.ndarray, c: np.ndarray | None, dt: float) -> Discrete:
    """Exact zero-order hold of dx/dt = A x + B u + c over dt (the paper's eq. (lin) discretised
    exactly; docs/architecture.md §9: the default).

    Parameters
    ----------
    a : numpy.ndarray, shape (n, n)
    b : numpy.ndarray, shape (n, m)
    c : numpy.ndarray, shape (n,), or None
        Affine term (f(x_s, u_s) away from a stationary point); None for none.
    dt : float
        Step length (s).

    Returns
    -------
    a_d : numpy.ndarray, shape (n, n)
        exp(A dt).
    b_d : numpy.ndarray, shape (n, m)
        integral_0^dt exp(A s) ds B.
    c_d : numpy.ndarray, shape (n,), or None
        integral_0^dt exp(A s) ds c (None when c is None).

    Notes
    -----
    One `scipy.linalg.expm` (Padé approximant with scaling and squaring) of the augmented
    matrix [[A, B, c], [0, 0, 0]] dt, as `scipy.signal.cont2discrete(method="zoh")` does.
    """
    n, m = b.shape
    k = n + m + (c is not None)
    block = np.zeros((k, k))
    block[:n, :n], block[:n, n:n + m] = a, b
    if c is not None:
        block[:n, -1] = c
    e = expm(block * dt)
    return e[:n, :n], e[:n, n:n + m], (e[:n, -1] if c is not None else None)


def euler(a: np.ndarray, b: np.ndarray, c: np.ndarray | None, dt: float) -> Discrete:
    """Forward Euler, the paper's eq. (dis): A_d = I + A dt, B_d = B dt, c_d = c dt.

    Parameters and returns as `zoh`; first order in dt.
    """
    return np.eye(a.shape[0]) + a * dt, b * dt, (c * dt if c is not None else None)


METHODS: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray | None, float], Discrete]] = {
    "zoh": zoh, "euler": euler}
