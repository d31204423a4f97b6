"""The constraints' correction of the unconstrained optimum, and its fallbacks.

The step's unconstrained optimum (the plan's force plus the feedback, or the
feed-forward v_ff) is the QP's optimum whenever no correction and no slack break a
row; then OSQP is not called. Otherwise OSQP computes the correction δb
(controller/qp.py), warm-started from zero or, while rows keep binding, from its last
iterate. When OSQP fails the previous solution is shifted by one stage, for at most
N − 1 steps, and then the unconstrained optimum (the LQR law of the same weights with
the reference's preview) is used until a solve succeeds again.
"""

from __future__ import annotations

import numpy as np

from controller.laws import ControlLaw
from controller.qp import NU, ROW_KINDS, CondensedQP
from controller.settings import ControllerSettings
from controller.solver import UPDATABLE, QPSolver, Solution, osqp_settings

#: A constraint is active when its multiplier exceeds this (OSQP's y, unscaled).
ACTIVE_TOL = 1e-6


def new_solver(qp: CondensedQP, settings: ControllerSettings) -> QPSolver:
    """OSQP set up for the QP (slow: its factorisation)."""
    return QPSolver(qp.P, qp.q, qp.A, qp.l0, qp.u0, osqp_settings(settings.solver, settings.dt))


class Correction:
    """The QP's correction of the step's first input, with its fallbacks.

    Args:
        qp: the condensed QP.
        solver: its solver (:class:`controller.solver.QPSolver`'s methods; a drop-in
            with the same methods may replace it: bench/codegen.py records the QPs).
    """

    def __init__(self, qp: CondensedQP, solver: QPSolver):
        self.qp = qp
        self.solver = solver
        self._zero_z = np.zeros(qp.A.shape[1])
        self._zero_db = np.zeros(qp.nb)
        self._solved: tuple[np.ndarray, np.ndarray] | None = None  # last solve's (v_ff, δb)
        self._plan_v: np.ndarray | None = None  # the plan's v when not the solved one
        self._plan_age = 0  # stages the shifted plan has been shifted by
        self._active_last = False  # whether rows bound (or OSQP failed) in the last solve

    def first_input(
        self, lower: np.ndarray, upper: np.ndarray, v_ff: np.ndarray
    ) -> tuple[np.ndarray, ControlLaw, Solution | None, tuple[str, ...], float]:
        """The first stage's input v₀ (3,) for the rows' bounds (m,) shifted by the step
        and the feed-forward v_ff (3N,); with the law that gave it, OSQP's solution (None:
        not called), the binding constraint groups and the largest slack (a fraction of
        its limit)."""
        # lower.max(), upper.min(): argmax/argmin skip a ufunc reduction's set-up (~2 µs
        # each) and are as NaN-aware (a NaN is their first extreme)
        if lower[lower.argmax()] <= 0.0 <= upper[upper.argmin()]:
            # No correction and no slack meet every row: the QP's unconstrained optimum
            # (its q is zero) is feasible, hence optimal, and OSQP is not needed.
            self._solved = (v_ff, self._zero_db)
            self._plan_v, self._plan_age = None, 0
            self._active_last = False
            return v_ff[:NU], "mpc", None, (), 0.0
        self.solver.update_bounds(lower, upper)
        if not self._active_last:
            self.solver.warm_start(x=self._zero_z, y=self.qp.y_rest)
        result = self.solver.solve()
        if result.solved:
            # The plan v = v_ff + M δb is built only when asked for (a prediction, a
            # fallback); the first block is one stage, so the force needs δb[:3] only.
            self._solved = (v_ff, result.x[: self.qp.nb].copy())
            self._plan_v, self._plan_age = None, 0
            active, slack = self._active(result.x, result.y)
            self._active_last = bool(active) or slack > 0
            return v_ff[:NU] + self._solved[1][:NU], "mpc", result, active, slack
        # Keep OSQP's last iterate as the next warm start: the iterations of
        # consecutive hard steps add up instead of restarting from zero.
        self._active_last = True
        if self._solved is not None and self._plan_age < self.qp.N - 1:
            self._plan_age += 1
            k = NU * self._plan_age
            v = inputs(self.qp, *self._solved)
            self._plan_v = np.concatenate([v[k:], np.zeros(k)])
            return self._plan_v[:NU], "shifted", result, (), 0.0
        self._solved, self._plan_v = None, v_ff
        return v_ff[:NU], "lqr", result, (), 0.0

    def last_inputs(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The last step's plan as (v_ff, δb), its inputs v = :func:`inputs` (qp, v_ff, δb)
        (δb None: v_ff is v), left unmultiplied so that the caller forms v when needed."""
        return (self._plan_v, None) if self._plan_v is not None else self._solved

    def forget(self) -> None:
        """Forget the last solution (a restart: it says nothing of the new start)."""
        self._solved = None
        self._active_last = False

    def retuned(
        self, qp: CondensedQP, solver: QPSolver | None, settings: ControllerSettings
    ) -> None:
        """Switch to a re-tuned QP: its own solver, or (None: same shape) the values and
        updatable settings rewritten in the current one."""
        if solver is None:
            s = osqp_settings(settings.solver, settings.dt)
            self.solver.update_values(qp.P.data, qp.A.data, {k: s[k] for k in UPDATABLE})
        else:
            self.solver = solver
            self._solved = None
            self._zero_z = np.zeros(qp.A.shape[1])
            self._zero_db = np.zeros(qp.nb)
        self._active_last = False
        self.qp = qp

    def _active(self, z: np.ndarray, y: np.ndarray) -> tuple[tuple[str, ...], float]:
        slack = float(z[self.qp.nb :].max())
        slack = slack if slack > ACTIVE_TOL else 0.0  # ADMM leaves ~1e-10 where nothing binds
        binding = np.abs(y) > ACTIVE_TOL
        if not binding.any():
            return (), slack
        kinds = set(self.qp.row_kind[binding].tolist())
        return tuple(name for i, name in enumerate(ROW_KINDS) if i in kinds), slack


def inputs(qp: CondensedQP, v_ff: np.ndarray, db: np.ndarray | None) -> np.ndarray:
    """The pre-stabilised inputs v (3N,) = v_ff + M δb (δb None: v_ff is the plan's v)."""
    return v_ff if db is None else v_ff + qp.M @ db
