"""A thin, fast front end to OSQP for the control loop.

osqp-python's ``OSQP.solve`` builds a namespace of every info field and emits a
warning on each call; at tens of µs per MPC step that is a large share. This
adapter keeps the documented ``OSQP`` object for set-up and matrix updates and
talks to its extension object directly in the hot path (osqp is pinned to 1.x).
:func:`osqp_settings` gives the settings the MPC's QP is set up and re-tuned with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from controller.settings import SolverSettings

SOLVED = (int(osqp.SolverStatus.OSQP_SOLVED), int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE))
#: The settings a re-tune may change without a new set-up (:meth:`QPSolver.update_values`).
UPDATABLE = ("eps_abs", "eps_rel", "max_iter", "check_termination", "time_limit")


def osqp_settings(solver: SolverSettings, dt: float) -> dict:
    """OSQP settings for warm-started MPC.

    * ``adaptive_rho_interval`` fixed: OSQP's default times rho updates from the
      factorisation time, so iteration counts would vary from run to run and
      machine to machine; a fixed interval keeps them deterministic.
    * ``check_termination`` 1: OSQP runs only when a constraint can bind, from a
      zero correction and zero duals (or its last iterate while rows keep binding),
      and most such solves end after a few iterations; checking each one ends them
      at the first that converges (measured against 5 in bench/README.md).
    * ``polishing`` off: it costs a second factorisation per solve.
    * ``time_limit`` a fraction of the control period, so a hard QP never
      delays the command; the controller then falls back.
    """
    return dict(
        verbose=False,
        eps_abs=solver.eps_abs,
        eps_rel=solver.eps_rel,
        max_iter=solver.max_iter,
        rho=solver.rho,
        adaptive_rho=solver.adaptive_rho_interval > 0,
        adaptive_rho_interval=solver.adaptive_rho_interval,
        check_termination=solver.check_termination,
        polishing=False,
        warm_starting=True,
        time_limit=1e10 if solver.time_limit_fraction is None else solver.time_limit_fraction * dt,
    )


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
