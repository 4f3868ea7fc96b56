"""Discretisation of the linearised models, shared by the Kalman filter and the MPC:
x_{t+1} - x_s = A_d (x_t - x_s) + B_d (u_t - u_s) + c_d for dx/dt = A (x - x_s) + B (u - u_s) + c
with u held over each step."""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np
from scipy.linalg import expm

try:  # the compiled kernels behind scipy.linalg.expm (scipy >= 1.9)
    from scipy.linalg._matfuncs import pade_UV_calc, pick_pade_structure
except ImportError:  # pragma: no cover - another scipy: its public expm
    pade_UV_calc = pick_pade_structure = None

Discrete = tuple[np.ndarray, np.ndarray, np.ndarray | None]


@cache
def _triangles(n: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Flat indices of the strictly lower and the strictly upper triangle of an n x n matrix,
    each in the order a scan finds the first nonzero soonest in the filter's and the MPC's
    matrices (the first column, the first row)."""
    lower = tuple(i * n + j for j in range(n) for i in range(j + 1, n))
    upper = tuple(i * n + j for i in range(n) for j in range(i + 1, n))
    return lower, upper


def _neither_triangular(a: np.ndarray) -> bool:
    """Whether square `a` has a nonzero both below and above its diagonal (scipy's expm then
    takes its generic path), scanning only until it has found both."""
    flat = a.ravel()
    for triangle in _triangles(a.shape[0]):
        for k in triangle:
            if flat[k]:
                break
        else:  # all zero
            return False
    return True


def expm_dense(a: np.ndarray) -> np.ndarray:
    """`scipy.linalg.expm(a)` of a float64 square matrix, bit for bit, at less cost per call.

    For a matrix that is neither diagonal nor triangular, scipy's generic path (Al-Mohy &
    Higham's scaling and squaring with a Padé approximant) run by calling its compiled kernels
    directly, without expm's argument handling, which costs more than the kernels on the small
    matrices of the filter and the MPC (each called every step). A triangular or diagonal
    matrix, or a scipy without these kernels, goes to `scipy.linalg.expm` itself.
    test/test_model_fast_paths.py checks the two agree bit for bit.
    """
    n = a.shape[0]
    if pick_pade_structure is None or a.dtype != np.float64 or not _neither_triangular(a):
        return expm(a)
    work = np.empty((5, n, n))  # expm's scratch: the kernels overwrite it, the result in work[0]
    work[0] = a
    order, squarings = pick_pade_structure(work)
    if order < 0 or pade_UV_calc(work, order) != 0:  # out of memory or a LAPACK error: expm says which
        return expm(a)
    e = work[0]
    for _ in range(squarings):
        e = e @ e
    return e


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
    One `scipy.linalg.expm` (Padé approximant with scaling and squaring; `expm_dense`) of the
    augmented matrix [[A, B, c], [0, 0, 0]] dt, as `scipy.signal.cont2discrete(method="zoh")` does.
    """
    n, m = b.shape
    k = n + m + (c is not None)
    block = np.zeros((k, k))
    block[:n, :n], block[:n, n:n + m] = a, b
    if c is not None:
        block[:n, -1] = c
    e = expm_dense(block * dt)
    return e[:n, :n], e[:n, n:n + m], (e[:n, -1] if c is not None else None)


def euler(a: np.ndarray, b: np.ndarray, c: np.ndarray | None, dt: float) -> Discrete:
    """Forward Euler, the paper's eq. (dis): A_d = I + A dt, B_d = B dt, c_d = c dt.

    Parameters and returns as `zoh`; first order in dt.
    """
    return np.eye(a.shape[0]) + a * dt, b * dt, (c * dt if c is not None else None)


METHODS: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray | None, float], Discrete]] = {
    "zoh": zoh, "euler": euler}
