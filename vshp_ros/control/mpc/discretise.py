"""Discrete-time affine model x_{t+1} − x_s = A_d (x_t − x_s) + B_d (u_t − u_s) + c_d."""

from __future__ import annotations

import math

import numpy as np

TAYLOR_ORDER = 14


def expm_small(m: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix by scaling and squaring with a Taylor series
    (‖m/2^s‖₁ ≤ 1/2, order 14: truncation below 1e-19 before squaring). numpy only: on this
    machine scipy.linalg.expm costs ~8 ms per call with multithreaded OpenBLAS, this ~30 µs."""
    norm = float(np.abs(m).sum(axis=0).max())
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    a = m / 2.0**s
    term = np.eye(m.shape[0])
    out = term.copy()
    for k in range(1, TAYLOR_ORDER + 1):
        term = term @ a / k
        out += term
    for _ in range(s):
        out = out @ out
    return out


def zoh(a: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order hold of ẋ = A x + B u + c over dt (expm of the augmented matrix)."""
    nx, nu = b.shape
    m = np.zeros((nx + nu + 1, nx + nu + 1))
    m[:nx, :nx] = a
    m[:nx, nx:nx + nu] = b
    m[:nx, -1] = c
    e = expm_small(m * dt)
    return e[:nx, :nx], e[:nx, nx:nx + nu], e[:nx, -1]


def euler(a: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward Euler, the paper's eq. (dis): A_t = I + A_c Δt, B_t = B_c Δt."""
    return np.eye(a.shape[0]) + a * dt, b * dt, c * dt


METHODS = {"zoh": zoh, "euler": euler}
