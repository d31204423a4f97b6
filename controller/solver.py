"""A thin, fast front end to OSQP for the control loop.

osqp-python's ``OSQP.solve`` builds a namespace of every info field and emits a
warning on each call; at tens of µs per MPC step that is a large share. This
adapter keeps the documented ``OSQP`` object for set-up and matrix updates and
talks to its extension object directly in the hot path (osqp is pinned to 1.x).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

SOLVED = (int(osqp.SolverStatus.OSQP_SOLVED), int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE))


@dataclass(frozen=True)
class Solution:
    """One solve's outcome: status (OSQP's code and text), iterations, OSQP's own
    run time (s), objective, primal x (n,) and dual y (m,) (views: copy to keep)."""

    status_val: int
    status: str
    iterations: int
    run_time: float
    objective: float
    x: np.ndarray
    y: np.ndarray

    @property
    def solved(self) -> bool:
        return self.status_val in SOLVED


class QPSolver:
    """``min ½zᵀPz + qᵀz  s.t.  l ≤ Az ≤ u``, set up once; bounds and values change in place."""

    def __init__(self, P: sp.csc_matrix, q, A: sp.csc_matrix, l, u, settings: dict):  # noqa: E741
        self._osqp = osqp.OSQP()
        self._osqp.setup(P, q, A, l, u, **settings)
        self._ext = self._osqp._solver  # the C extension's solver object

    def update_bounds(self, l: np.ndarray, u: np.ndarray) -> None:  # noqa: E741
        self._ext.update_data_vec(q=None, l=l, u=u)

    def update_values(self, P_x: np.ndarray, A_x: np.ndarray, settings: dict) -> None:
        """New matrix values with the same sparsity, and new updatable settings."""
        self._osqp.update(Px=P_x, Ax=A_x)
        self._osqp.update_settings(**settings)

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        self._ext.warm_start(x, y)

    def solve(self) -> Solution:
        self._ext.solve()
        info = self._ext.info
        solution = self._ext.solution
        return Solution(
            info.status_val,
            info.status,
            info.iter,
            info.run_time,
            info.obj_val,
            solution.x,
            solution.y,
        )
