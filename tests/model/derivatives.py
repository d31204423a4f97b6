"""Numerical derivatives for the model's tests."""

from __future__ import annotations

import numpy as np


def central_difference(f, v0, h=1e-6):
    """∂f/∂v at v0 by central differences, (len(f), len(v0)); h relative to max(1, |v0_j|)."""
    columns = []
    for j in range(len(v0)):
        step = h * max(1.0, abs(v0[j]))
        dv = np.zeros(len(v0))
        dv[j] = step
        columns.append((f(v0 + dv) - f(v0 - dv)) / (2 * step))
    return np.column_stack(columns)
