"""The anti-sway MPC: a planned payload path in, force out, with fallbacks and stats.

Each move is planned for the payload (controller/reference.py: Ruckig, then two moving
averages); the pendulum's flat output (model/flatness.py) turns that path into the
state and force trajectory the plant can follow with the load arriving still. The MPC
works in deviation coordinates about that plan: its unconstrained optimum is the plan's
force plus the DARE gain on the deviation, and its QP (controller/qp.py) adds only what
the constraints need. Everything a step needs from the plan is computed once per move on
the control grid, so a step reads one row of it. The length estimate
(controller/adaptation.py) offers a new model through :meth:`plant_estimate`; applying
it bends the plan to start from where the payload is. ``plan.payload: false`` gives the
first landing's controller: the end-effector's Ruckig path with a feed-forward sway.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from controller.adaptation import LengthEstimator
from controller.estimator import ND, DisturbanceEstimator
from controller.laws import ControlLaw
from controller.qp import NU, NX, ROW_KINDS, CondensedQP
from controller.reference import (
    Reference,
    TargetError,
    horizontal_accel_cap,
    payload_shaping,
)
from controller.settings import ControllerSettings, ReferenceLimits, SolverSettings
from controller.solver import QPSolver
from model import POS, SWAY, SWAY_RATE, VEL, PlantParams
from model.flatness import flat_output, flat_states, path_point

#: Velocities and sway offsets/rates beyond this are not a state of the rig, m/s or m.
MAX_RATE = 100.0
#: Replans at half the acceleration before a move that leaves the workspace is refused.
WORKSPACE_RETRIES = 4
#: The shortest correction of the plan after the model changed, s.
CORRECTION_MIN_S = 0.5
#: A constraint is active when its multiplier exceeds this (OSQP's y, unscaled).
ACTIVE_TOL = 1e-6


@dataclass(slots=True)
class StepStats:
    """What one step did.

    Attributes:
        t: the step's time, s.
        law: which law produced the force: ``"mpc"`` (OSQP's solution), ``"shifted"``
            (the previous plan shifted by one stage, when OSQP failed) or ``"lqr"``
            (the unconstrained optimum — the LQR law of the same weights with the
            reference's preview — when there was no plan to shift).
        status: OSQP's status string.
        iterations: ADMM iterations.
        solve_time_us: OSQP's own run time (update excluded), µs.
        cost: the QP's objective value (without the constant part).
        active: names of the constraint groups that bind: force, sway, workspace, velocity.
        slack: the largest soft-constraint violation, as a fraction of its limit.
        u: the force returned, N (3,).
        reference_done: whether the reference has reached its target.
        disturbance: the estimated [d_u (3) N on the end-effector, d_s (2) N on the
            sphere] (zeros with the estimator off).
    """

    t: float
    law: ControlLaw
    status: str
    iterations: int
    solve_time_us: float
    cost: float
    active: tuple[str, ...]
    slack: float
    u: tuple[float, float, float]
    reference_done: bool
    disturbance: tuple[float, ...]


def osqp_settings(solver: SolverSettings, dt: float) -> dict:
    """OSQP settings for warm-started MPC.

    * ``adaptive_rho_interval`` fixed: OSQP's default times rho updates from the
      factorisation time, so iteration counts would vary from run to run and
      machine to machine; a fixed interval keeps them deterministic.
    * ``check_termination`` 1: the warm start (zero correction, zero duals) is
      exact whenever no constraint binds, which is most steps, and then one
      iteration ends the solve. Measured in the closed loop: step median 68 µs
      with 1 against 112 µs with 5 (OSQP's own time 15 against 41 µs); a checked
      iteration costs more, but the binding steps (p99 ≈ 25 iterations) are few.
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
class _PlanRows:
    """The MPC's plan terms per step of a move (k = row; the last row: at rest).

    Attributes:
        key: what they were computed for (reference version, dt, plant, QP).
        states: the plan's states on the grid, (n, 10); rows: each row's first stage.
        shift (rows, m), u_ff (rows, 3): the bound shift and force feed-forward.
        drift (rows, 10) or None: the plan's nonlinear drift, for the estimator.
        xi (rows, 13): the plan's part of ξ₀, [x*_k; u*_{k−1} − u_op].
    """

    key: tuple
    states: np.ndarray
    rows: np.ndarray
    shift: np.ndarray
    u_ff: np.ndarray
    drift: np.ndarray | None
    xi: np.ndarray


@dataclass
class Tuning:
    """A re-tune prepared off the control loop (see :meth:`AntiSwayController.prepare`)."""

    settings: ControllerSettings
    qp: CondensedQP
    estimator: DisturbanceEstimator | None
    solver: QPSolver | None = field(default=None)  # a new solver when the QP's shape changed
    plant: PlantParams | None = field(default=None)  # the model it was built for


class AntiSwayController:
    """MPC that moves the end-effector along a Ruckig reference while damping the sway.

    Args:
        plant: the model's plant parameters (what the controller believes).
        settings: the controller's settings.

    Use: ``set_target(position)``, then ``u = step(t, x)`` once per control period
    with the measured state x (10,); ``stats`` describes the last step.
    """

    def __init__(self, plant: PlantParams, settings: ControllerSettings):
        self.plant = plant
        self.settings = settings
        self.qp = CondensedQP(plant, settings)
        self._solver = self._new_solver(self.qp, settings)
        self.estimator = (
            DisturbanceEstimator(plant, settings) if settings.estimator.enabled else None
        )
        self.reference = build_reference(plant, settings)
        self._length = (
            LengthEstimator(plant, settings.dt)
            if settings.plan.payload and settings.plan.adapt_length
            else None
        )
        self._prior_length = plant.l
        self._jumps = 0
        self._plan: _PlanRows | None = None  # the MPC's plan terms on the move's grid
        self._plan_k = 0  # the row of the last step
        self._qp_generation = 0  # counts QPs applied (the plan terms depend on the QP)
        self._drift: np.ndarray | None = None  # the plan's nonlinear drift (estimator)
        self._x: np.ndarray | None = None  # the last measured state
        #: Why the target given before the first step was refused there (None: it was not).
        self.target_error: str | None = None
        self._started = False
        self._pending: tuple[np.ndarray, ReferenceLimits | None] | None = None
        self._u_prev = self.qp.u_op.copy()
        self._t = 0.0
        self._solved: tuple[np.ndarray, np.ndarray] | None = None  # last solve's (v_ff, δb)
        self._plan_v: np.ndarray | None = None  # the plan's v when not the solved one
        self._zero_z = np.zeros(self.qp.A.shape[1])
        self._sway_gain = _sway_gain(plant)
        self._w = np.zeros(NX + ND + NU)
        self._buffers(self.qp)
        self._affine_maps()
        self._sane_bounds(settings)
        self._plan_age = 0
        self._active_last = False
        self.stats: StepStats | None = None

    # -- targets ------------------------------------------------------------------
    def set_target(self, position, limits: ReferenceLimits | None = None, t: float | None = None):
        """Move to ``position`` (3,) m; replans from the reference's current state.

        Args:
            position: target, inside the workspace.
            limits: optional per-move velocity/acceleration/jerk limits.
            t: the time of the request, s (default: the last step's time).

        Returns:
            The move's duration, s (None before the first step: it is planned then).

        Raises:
            TargetError: outside the workspace, malformed, or not plannable.
        """
        target = self.reference.check_target(position)
        if not self._started:
            self._pending = (target, limits)
            return None
        return self._plan_move(self._t if t is None else t, target, limits)

    def _plan_move(self, t: float, target: np.ndarray, limits: ReferenceLimits | None) -> float:
        """Plan a move; with the payload plan, also the end-effector's path, which must
        stay in the workspace too (the inverted pole's end-effector overshoots its payload
        by up to l·a/g when braking, and backs off as much when starting). A move that
        would leave it is replanned with half the acceleration and jerk, up to
        WORKSPACE_RETRIES times, then refused; a refusal leaves the reference as it was.
        """
        ref = self.reference
        if not self.settings.plan.payload:
            return ref.set_target(t, target, limits)
        before = ref.snapshot()
        move = limits or self.settings.reference
        for _ in range(WORKSPACE_RETRIES + 1):
            duration = ref.set_target(t, target, move)
            outside = self._outside_workspace(self._plan_ahead().states)
            if outside is None:
                return duration
            ref.restore(before)
            self._plan_ahead()
            move = ReferenceLimits(
                move.velocity,
                tuple(0.5 * a for a in move.acceleration),
                tuple(0.5 * j for j in move.jerk),
            )
        raise TargetError(
            f"the end-effector's path to this target would leave the workspace ({outside}), "
            f"even at 1/{2**WORKSPACE_RETRIES} of the acceleration: the pole's lead needs room"
        )

    def _outside_workspace(self, states: np.ndarray) -> str | None:
        """Where the planned end-effector positions (n, 10) leave the workspace, or None."""
        lim = self.settings.limits
        lo, hi = states[:, :3].min(axis=0), states[:, :3].max(axis=0)
        out = [
            f"{axis} spans [{a:.4g}, {b:.4g}], the workspace [{low}, {high}]"
            for axis, a, b, low, high in zip(
                "xyz", lo, hi, lim.workspace_min, lim.workspace_max, strict=True
            )
            if a < low - 1e-6 or b > high + 1e-6
        ]
        return "; ".join(out) or None

    def _checked(self, x) -> np.ndarray:
        """x as a (10,) array if it is a state this rig can be in; ValueError otherwise."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (NX,) or not math.isfinite(x.sum()):  # NaN and inf propagate
            raise ValueError(f"state must be {NX} finite numbers (got {x.tolist()})")
        if not (self._sane_lo <= x).all() or not (x <= self._sane_hi).all():
            raise ValueError(
                f"state {x.tolist()} is not one this rig can be in: its position is beyond "
                f"the workspace by more than the workspace's size, or a rate beyond {MAX_RATE}"
            )
        return x

    def _sane_bounds(self, settings: ControllerSettings) -> None:
        """The box a measured state must lie in to be acted on (10,) each: the workspace
        extended by its size on each side, rates below MAX_RATE."""
        lo = np.asarray(settings.limits.workspace_min, dtype=float)
        hi = np.asarray(settings.limits.workspace_max, dtype=float)
        self._sane_lo = np.r_[2 * lo - hi, np.full(NX - 3, -MAX_RATE)]
        self._sane_hi = np.r_[2 * hi - lo, np.full(NX - 3, MAX_RATE)]

    def _buffers(self, qp: CondensedQP) -> None:
        """The reference vector r̄ = [x_ref (N+1, 10), u_ref (N, 3)] and its views."""
        self._ref = np.zeros(qp.n_ref)
        self._ref_x = self._ref[: NX * (qp.N + 1)].reshape(qp.N + 1, NX)
        self._ref_u = self._ref[NX * (qp.N + 1) :].reshape(qp.N, NU)
        self._ff_cache: tuple | None = None
        self._zero_v = np.zeros(NU * qp.N)

    def reset(self, t: float, x) -> None:
        """Restart the reference from the measured state x (10,), e.g. after a watchdog fault.

        Raises:
            ValueError: x is not a state this rig can be in (see :meth:`step`).
        """
        x = self._checked(x)
        self.reference.reset(t, *plan_start(self.plant, self.settings, x))
        if self._length is not None:
            self._length.reset()
        self._drift = None
        self._plan_ahead()
        self._u_prev = self.qp.u_op.copy()  # the last force is stale after a gap
        if self.estimator is not None:
            self.estimator.reset(x)
        self._solved = None
        self._active_last = False
        self._started = True

    # -- the step -----------------------------------------------------------------
    def step(self, t: float, x) -> np.ndarray:
        """The force (3,) N for measured state x (10,) at time t s."""
        x = self._checked(x)
        qp = self.qp
        if not self._started:
            self.reset(t, x)
            if self._pending is not None:
                try:
                    self._plan_move(t, *self._pending)
                except TargetError as exc:  # known only now, from the measured start
                    self.target_error = str(exc)
                self._pending = None
        self._t = t
        self._x = x
        # w = [x̂ (10), d̂ (5), u_prev (3)]: the MPC's deviation state about the steady
        # state the disturbance estimate implies, its bound shift and its force are
        # affine in w (see _affine_maps).
        w = self._w
        if self.estimator is not None:
            self.estimator.update(x, self._u_prev, self._drift)
            w[: NX + ND] = self.estimator.z
        else:
            w[:NX] = x
        w[NX + ND :] = self._u_prev
        if self._length is not None:
            jumps = self.estimator.jumps if self.estimator is not None else 0
            if jumps != self._jumps:  # a push: not the pendulum's own motion
                self._jumps = jumps
                self._length.reset()
            self._length.update(x)
        if self.settings.plan.payload:
            v_ff, shift_ff, u_ff = self._plan_terms(t)
        else:
            v_ff, shift_ff = self._feed_forward(t)
            u_ff = None
        shift = self._G_w @ w
        shift += shift_ff
        self._solver.update_bounds(qp.l0 - shift, qp.u0 - shift)
        if not self._active_last:
            self._solver.warm_start(x=self._zero_z, y=qp.y_rest)
        result = self._solver.solve()
        active: tuple[str, ...] = ()
        slack = 0.0
        N = qp.N
        if result.solved:
            law = "mpc"
            # The plan v = v_ff + M δb is built only when asked for (plan(), a fallback);
            # the first block is one stage, so the force needs δb[:3] only.
            self._solved = (v_ff, result.x[: qp.nb].copy())
            self._plan_v, self._plan_age = None, 0
            first = v_ff[:NU] + self._solved[1][:NU]
            active, slack = self._active(result.x, result.y)
            self._active_last = bool(active) or slack > 0
        elif self._solved is not None and self._plan_age < N - 1:
            self._plan_age += 1
            k = NU * self._plan_age
            v = self._inputs(*self._solved)
            self._plan_v = np.concatenate([v[k:], np.zeros(k)])
            first = self._plan_v[:NU]
            law = "shifted"
        else:
            self._solved, self._plan_v = None, v_ff
            first = v_ff[:NU]
            law = "lqr"
        if law != "mpc":
            # Keep OSQP's last iterate as the next warm start: the iterations of
            # consecutive hard steps add up instead of restarting from zero.
            self._active_last = True
        u = self._K_w @ w
        u += self._c_u
        u += first
        if u_ff is not None:
            u += u_ff
        np.minimum(np.maximum(u, qp.force_min, out=u), qp.force_max, out=u)
        self._u_prev = u
        self.stats = StepStats(
            t=t,
            law=law,
            status=result.status,
            iterations=result.iterations,
            solve_time_us=result.run_time * 1e6,
            cost=result.objective if law == "mpc" else float("nan"),
            active=active,
            slack=slack,
            u=(float(u[0]), float(u[1]), float(u[2])),
            reference_done=t >= self.reference.end_time(),
            disturbance=tuple(self.estimator.z[NX:].tolist()) if self.estimator else (0.0,) * 5,
        )
        return u.copy()

    def _plan_terms(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The MPC about the plan: (v_ff = 0 (3N,), the rows' bound shift (m,), u_ff (3,)).

        In deviation coordinates δx = x − x*, δu = u − u* about the planned trajectory
        (x*, u*) the reference is zero, so the unconstrained optimum is δv = 0 and the
        force u* − K ξ₀: the plan's own force plus the LQR gain on the deviation. The
        rows bound absolute values, so they shift by their value on the plan
        (R_plan r̄) and by the plan's part of ξ₀. All of it is computed per move on the
        control grid (:meth:`_plan_ahead`); a step on the grid reads one row of it.
        """
        ref, dt = self.reference, self.settings.dt
        if t >= ref.end_time():
            k = -1  # at rest: the last row, the target's equilibrium
        else:
            j = (t - ref.start_time) / dt
            k = round(j)
            if abs(j - k) > 1e-6 or k < 0:  # off the grid: this step's own window
                plan = self._plan_rows(*self._flat(ref.sample(t, dt, self.qp.N + 1)), 1)
                self._plan, self._plan_k = plan, 0
                self._drift = None if self.estimator is None else plan.drift[0]
                return self._zero_v, plan.shift[0], plan.u_ff[0]
        plan = self._plan
        if plan is None or plan.key != self._plan_key() or k >= plan.shift.shape[0]:
            plan = self._plan_ahead(k + 1)
        self._plan_k = k
        self._drift = None if self.estimator is None or k < 0 else plan.drift[k]
        return self._zero_v, plan.shift[k], plan.u_ff[k]

    def _plan_key(self) -> tuple:
        return (self.reference.version, self.settings.dt, self.plant, self._qp_generation)

    def _plan_ahead(self, min_steps: int = 0) -> _PlanRows | None:
        """Run the flat map over the move's whole control grid (about a ms) and the MPC's
        plan terms for every step on it, so the steps only read them: called when a move
        is planned or the model changes, not in the step."""
        if not self.settings.plan.payload:
            return None
        ref, dt, N = self.reference, self.settings.dt, self.qp.N
        steps = max(int(np.ceil((ref.end_time() - ref.start_time) / dt)) + 2, min_steps)
        X, U = self._flat(ref.sample(ref.start_time, dt, steps + N + 1))
        self._plan = self._plan_rows(X, U, steps)
        self._plan_k = 0
        return self._plan

    def _plan_rows(self, X: np.ndarray, U: np.ndarray, steps: int) -> _PlanRows:
        """The plan terms of ``steps`` steps from states X (steps+N, 10) and held forces
        U (steps+N, 3), plus a last row for rest at the path's end (k = −1)."""
        qp, N = self.qp, self.qp.N
        target = np.r_[self.reference.target, np.zeros(NX - 3)]
        X = np.vstack([X[: steps + N], np.tile(target, (N + 1, 1))])
        U = np.vstack([U[: steps + N], np.tile(qp.u_op, (N + 1, 1))])
        rows = np.r_[np.arange(steps), X.shape[0] - N - 1]  # window starts, the rest one
        du = U - qp.u_op
        windows_x = np.lib.stride_tricks.sliding_window_view(X, (N + 1, NX))[rows, 0]
        windows_u = np.lib.stride_tricks.sliding_window_view(du, (N, NU))[rows, 0]
        r_bar = np.hstack([windows_x.reshape(rows.size, -1), windows_u.reshape(rows.size, -1)])
        xi = np.hstack([X[rows], du[np.maximum(rows - 1, 0)]])  # [x*_k; u*_{k−1} − u_op]
        xi[-1, NX:] = 0.0
        shift = (qp.R_plan @ r_bar.T).T - xi @ qp.G_xi.T + self._c_shift
        u_ff = xi @ qp.K.T + du[rows]
        drift = None
        if self.estimator is not None:
            A, B = self.estimator.A[:NX, :NX], self.estimator.B[:NX]
            drift = X[rows + 1] - X[rows] @ A.T - du[rows] @ B.T
        return _PlanRows(self._plan_key(), X, rows, shift, u_ff, drift, xi)

    def _flat(self, s) -> tuple[np.ndarray, np.ndarray]:
        """States (n, 10) and held forces (n−1, 3) along n samples of the payload path.

        The force held over a period is the mean of the plan's at its two ends: the
        plan's force changes within a period, and holding its start value would lag
        the plan by half a period (second-order accurate instead of first).
        """
        X, U = flat_states(self.plant, s.position, s.velocity, s.acceleration, s.jerk, s.snap)
        return X[:-1], 0.5 * (U[:-1] + U[1:])

    def _feed_forward(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The exact unconstrained optimum v_ff (3N,) and its bound shift G_v v_ff (m,),
        tracking the end-effector path with the sway feed-forward s·l·a/g (plan.payload
        off). Both are constant once the reference is at rest, so they are cached then.
        """
        ref = self.reference
        at_rest = t >= ref.end_time()
        if at_rest and self._ff_cache is not None and self._ff_cache[0] == ref.version:
            return self._ff_cache[1], self._ff_cache[2]
        qp = self.qp
        samples = ref.sample(t, self.settings.dt, qp.N)
        x_ref, u_ref = self._ref_x, self._ref_u  # views into self._ref
        x_ref[:, POS] = samples.position
        x_ref[:, VEL] = samples.velocity
        np.multiply(self._sway_gain, samples.acceleration[:, :2], out=x_ref[:, SWAY])
        np.multiply(self._sway_gain, samples.jerk[:, :2], out=x_ref[:, SWAY_RATE])
        np.multiply(self.plant.total_mass, samples.acceleration[: qp.N], out=u_ref)
        v_ff = qp.FF @ self._ref
        shift_ff = qp.G_v @ v_ff
        shift_ff += self._c_shift
        if at_rest:
            self._ff_cache = (ref.version, v_ff, shift_ff)
        return v_ff, shift_ff

    def _active(self, z: np.ndarray, y: np.ndarray) -> tuple[tuple[str, ...], float]:
        slack = float(z[self.qp.nb :].max())
        slack = slack if slack > ACTIVE_TOL else 0.0  # ADMM leaves ~1e-10 where nothing binds
        binding = np.abs(y) > ACTIVE_TOL
        if not binding.any():
            return (), slack
        kinds = set(self.qp.row_kind[binding].tolist())
        return tuple(name for i, name in enumerate(ROW_KINDS) if i in kinds), slack

    def plan(self) -> np.ndarray:
        """The last step's predicted states over the horizon, (N+1, 10)."""
        if self.stats is None:
            raise RuntimeError("no step yet")
        xi0 = self._T_w @ self._w + self._c_xi
        offset = self._steady[:NX] @ self._w[NX : NX + ND]
        v = self._plan_v if self._plan_v is not None else self._inputs(*self._solved)
        if self.settings.plan.payload:  # deviations about the plan
            plan, k = self._plan, self._plan_k
            start = plan.rows[k]
            x_plan = plan.states[start : start + self.qp.N + 1]
            return self.qp.predict(xi0 - plan.xi[k], v)[:, :NX] + offset + x_plan
        return self.qp.predict(xi0, v)[:, :NX] + offset

    def _inputs(self, v_ff: np.ndarray, db: np.ndarray) -> np.ndarray:
        """The plan's pre-stabilised inputs v (3N,) from the feed-forward and the correction."""
        return v_ff + self.qp.M @ db

    def _affine_maps(self) -> None:
        """The maps from w = [x̂ (10), d̂ (5), u_prev (3)] used in every step.

        With the steady-state shift Δ = S d̂ (13: [Δx; Δu]), the MPC's initial state is
        ξ₀ = [x̂ − Δx; u_prev − u_op − Δu] = T w + c_ξ; the rows' bounds shift by
        G_ξ ξ₀ + C_rows Δ (+ the feed-forward's part) = G_w w + c_shift; the force is
        u_op + Δu − K ξ₀ + v₀ = K_w w + c_u + v₀.
        """
        qp = self.qp
        S = self.estimator.steady if self.estimator is not None else np.zeros((NX + NU, ND))
        T = np.zeros((NX + NU, NX + ND + NU))
        T[:NX, :NX] = np.eye(NX)
        T[:, NX : NX + ND] = -S
        T[NX:, NX + ND :] = np.eye(NU)
        c_xi = np.r_[np.zeros(NX), -qp.u_op]
        from_d = np.zeros((NX + NU, NX + ND + NU))
        from_d[:, NX : NX + ND] = S
        self._steady = S
        self._T_w, self._c_xi = T, c_xi
        self._G_w = qp.G_xi @ T + qp.C_rows @ from_d
        self._c_shift = qp.G_xi @ c_xi
        self._K_w = -qp.K @ T + from_d[NX:]
        self._c_u = qp.u_op - qp.K @ c_xi

    # -- re-tuning ----------------------------------------------------------------
    def prepare(self, settings: ControllerSettings, plant: PlantParams | None = None) -> Tuning:
        """Build everything a re-tune needs; pure and slow (tens of ms), so call it
        outside the control loop and hand the result to :meth:`apply`.

        Args:
            settings: the new settings.
            plant: a new model (e.g. :meth:`plant_estimate`'s); default: the current one.
        """
        plant = self.plant if plant is None else plant
        qp = CondensedQP(plant, settings)
        same_shape = qp.A.shape == self.qp.A.shape and qp.A.nnz == self.qp.A.nnz
        solver = None if same_shape else self._new_solver(qp, settings)
        estimator = DisturbanceEstimator(plant, settings) if settings.estimator.enabled else None
        return Tuning(settings, qp, estimator, solver, plant)

    def apply(self, tuning: Tuning) -> None:
        """Switch to a prepared re-tune before the next step (cheap: values in place)."""
        if tuning.solver is None:
            s = osqp_settings(tuning.settings.solver, tuning.settings.dt)
            updatable = ("eps_abs", "eps_rel", "max_iter", "check_termination", "time_limit")
            self._solver.update_values(
                tuning.qp.P.data, tuning.qp.A.data, {k: s[k] for k in updatable}
            )
        else:
            self._solver = tuning.solver
            self._solved = None
            self._zero_z = np.zeros(tuning.qp.A.shape[1])
        self._active_last = False
        self.qp = tuning.qp
        self._buffers(tuning.qp)
        if tuning.estimator is not None and self.estimator is not None:
            tuning.estimator.z = self.estimator.z  # keep what has been learnt
        self.estimator = tuning.estimator
        self._affine_maps()
        self._qp_generation += 1  # the plan terms are the QP's: recomputed below
        self._sane_bounds(tuning.settings)
        settings_changed = tuning.settings != self.settings
        self.settings = tuning.settings
        if settings_changed:  # a new model keeps the running move's shaping
            smoothing, jerk_cap = _shaping(self.plant, tuning.settings)
            self.reference.retune(
                tuning.settings.reference,
                tuning.settings.limits,
                horizontal_accel_cap(tuning.settings.limits, tuning.settings.reference, self.plant),
                smoothing,
                jerk_cap,
            )
        # the plan terms last: they read the retuned reference (a step never builds them)
        if tuning.plant is not None and tuning.plant != self.plant:
            self.plant = tuning.plant
            self._sway_gain = _sway_gain(self.plant)
            self._restart_plan_from_state()
        elif self._started:
            self._plan_ahead()

    def _restart_plan_from_state(self) -> None:
        """After a new model, bend the plan so it starts from where the payload is.

        The flat map of the new model reads the last measured state as a payload
        point, velocity, acceleration and jerk; the plan gets a smooth correction
        from that deviation to none by the move's end (reference.correct), so the
        new model's plan has no jump for the feedback to chase.
        """
        if not (self.settings.plan.payload and self._started and self._x is not None):
            return
        ref = self.reference
        now = ref.sample(self._t, self.settings.dt, 0)
        plan = np.array(
            [now.position[0], now.velocity[0], now.acceleration[0], now.jerk[0], now.snap[0]]
        )
        actual = flat_output(self.plant, self._x, self._u_prev, plan[2:, 2])
        ref.correct(self._t, actual - plan, CORRECTION_MIN_S)
        self._plan_ahead()

    def plant_estimate(self) -> PlantParams | None:
        """The model with the pole length the sway shows, when it differs from the
        current model's by more than plan.adapt_threshold (None otherwise, or with
        plan.adapt_length off). Re-tune with it off the loop:
        ``ctl.apply(ctl.prepare(ctl.settings, ctl.plant_estimate()))``.

        The estimate is held within [0.5, 2]× the configured length.
        """
        if self._length is None:
            return None
        length = self._length.length
        if length is None:
            return None
        length = min(max(length, 0.5 * self._prior_length), 2.0 * self._prior_length)
        if abs(length / self.plant.l - 1.0) < self.settings.plan.adapt_threshold:
            return None
        return dataclasses.replace(self.plant, l=length)

    def retune(self, settings: ControllerSettings) -> None:
        """:meth:`prepare` then :meth:`apply`, for library use between steps."""
        self.apply(self.prepare(settings))

    @staticmethod
    def _new_solver(qp: CondensedQP, settings: ControllerSettings) -> QPSolver:
        return QPSolver(qp.P, qp.q, qp.A, qp.l0, qp.u0, osqp_settings(settings.solver, settings.dt))


def _sway_gain(plant: PlantParams) -> float:
    """The end-effector reference's feed-forward sway per m/s² (plan.payload off), s²."""
    return plant.sign * plant.l / plant.g


def _shaping(plant: PlantParams, settings: ControllerSettings) -> tuple[float, float | None]:
    """The payload path's moving-average width, s, and horizontal jerk cap, m/s³
    ((0, None) without the payload plan)."""
    plan = settings.plan
    if not plan.payload:
        return 0.0, None
    if plan.smoothing_s is not None:
        return plan.smoothing_s, None
    return payload_shaping(settings.limits, settings.reference, plant, settings.dt)


def plan_start(
    plant: PlantParams, settings: ControllerSettings, x
) -> tuple[np.ndarray, np.ndarray]:
    """Where a reference restarted from the state x (10,) starts: position and velocity
    (3,) each, of the payload path's point (plan.payload) or of the end-effector."""
    x = np.asarray(x, dtype=float)
    if settings.plan.payload:
        return path_point(plant, x)
    return x[POS].copy(), x[VEL].copy()


def build_reference(plant: PlantParams, settings: ControllerSettings, position=(0.0, 0.0, 0.0)):
    """The reference a controller of these settings plans with, at rest at ``position``
    (3,) m: its limits, its caps and its smoothing (no controller needed)."""
    smoothing, jerk_cap = _shaping(plant, settings)
    return Reference(
        settings.reference,
        settings.limits,
        np.asarray(position, dtype=float),
        max_horizontal_accel=horizontal_accel_cap(settings.limits, settings.reference, plant),
        smoothing_s=smoothing,
        max_horizontal_jerk=jerk_cap,
    )


__all__ = [
    "AntiSwayController",
    "StepStats",
    "TargetError",
    "Tuning",
    "build_reference",
    "osqp_settings",
    "plan_start",
]
