"""Exact zero-order-hold discretisation of a linear system (numpy only)."""

from __future__ import annotations

import math
from numbers import Real

import numpy as np


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series.

    Accurate to machine precision for the small, well-scaled matrices of this
    project (the series runs on a matrix of norm below 0.5).
    """
    M = np.asarray(M, dtype=float)
    norm = np.linalg.norm(M, 1)
    squarings = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    S = M / 2.0**squarings
    result = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 30):
        term = term @ S / k
        result = result + term
        if np.linalg.norm(term, 1) < 1e-18 * np.linalg.norm(result, 1):
            break
    for _ in range(squarings):
        result = result @ result
    return result


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ẋ = A x + B u with u held over each step.

    Args:
        A: (n, n) continuous state matrix.
        B: (n, m) continuous input matrix.
        dt: step, s (finite, > 0).

    Returns:
        (Ad, Bd): (n, n) and (n, m), with x[k+1] = Ad x[k] + Bd u[k].
    """
    if not (isinstance(dt, Real) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number of seconds > 0 (got {dt!r})")
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A
    block[:n, n:] = B
    E = expm(block * dt)
    return E[:n, :n], E[:n, n:]
