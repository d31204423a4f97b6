"""The anti-sway MPC: Ruckig reference in, force out, with fallbacks and stats."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.estimator import ND, DisturbanceEstimator
from controller.qp import NU, NX, ROW_KINDS, CondensedQP
from controller.reference import Reference, TargetError
from controller.settings import ControllerSettings, ReferenceLimits, SolverSettings
from controller.solver import QPSolver
from model import PlantParams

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
    law: str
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


@dataclass
class Tuning:
    """A re-tune prepared off the control loop (see :meth:`AntiSwayController.prepare`)."""

    settings: ControllerSettings
    qp: CondensedQP
    estimator: DisturbanceEstimator | None
    solver: QPSolver | None = field(default=None)  # a new solver when the QP's shape changed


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
        self.reference = Reference(
            settings.reference,
            settings.limits,
            np.zeros(3),
            max_horizontal_accel=self._horizontal_accel_cap(settings),
        )
        self._started = False
        self._pending: tuple[np.ndarray, ReferenceLimits | None] | None = None
        self._u_prev = self.qp.u_op.copy()
        self._t = 0.0
        self._solved: tuple[np.ndarray, np.ndarray] | None = None  # last solve's (v_ff, δb)
        self._plan_v: np.ndarray | None = None  # the plan's v when not the solved one
        self._zero_z = np.zeros(self.qp.A.shape[1])
        self._sway_gain = plant.sign * plant.l / plant.g  # feed-forward sway per m/s², s²
        self._w = np.zeros(NX + ND + NU)
        self._buffers(self.qp)
        self._affine_maps()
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
        return self.reference.set_target(self._t if t is None else t, target, limits)

    def _buffers(self, qp: CondensedQP) -> None:
        """The reference vector r̄ = [x_ref (N+1, 10), u_ref (N, 3)] and its views."""
        self._ref = np.zeros(qp.n_ref)
        self._ref_x = self._ref[: NX * (qp.N + 1)].reshape(qp.N + 1, NX)
        self._ref_u = self._ref[NX * (qp.N + 1) :].reshape(qp.N, NU)
        self._ff_cache: tuple[int, np.ndarray, np.ndarray] | None = None

    def reset(self, t: float, x) -> None:
        """Restart the reference from the measured state x (10,), e.g. after a watchdog fault."""
        x = np.asarray(x, dtype=float)
        self.reference.reset(t, x[0:3], x[3:6])
        self._u_prev = self.qp.u_op.copy()  # the last force is stale after a gap
        if self.estimator is not None:
            self.estimator.reset(x)
        self._solved = None
        self._active_last = False
        self._started = True

    # -- the step -----------------------------------------------------------------
    def step(self, t: float, x) -> np.ndarray:
        """The force (3,) N for measured state x (10,) at time t s."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (NX,) or not math.isfinite(x.sum()):  # NaN and inf propagate
            raise ValueError(f"state must be {NX} finite numbers (got {x.tolist()})")
        qp = self.qp
        if not self._started:
            self.reset(t, x)
            if self._pending is not None:
                self.reference.set_target(t, *self._pending)
                self._pending = None
        self._t = t
        # w = [x̂ (10), d̂ (5), u_prev (3)]: the MPC's deviation state about the steady
        # state the disturbance estimate implies, its bound shift and its force are
        # affine in w (see _affine_maps).
        w = self._w
        if self.estimator is not None:
            self.estimator.update(x, self._u_prev)
            w[: NX + ND] = self.estimator.z
        else:
            w[:NX] = x
        w[NX + ND :] = self._u_prev
        v_ff, shift_ff = self._feed_forward(t)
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

    def _feed_forward(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The exact unconstrained optimum v_ff (3N,) and its bound shift G_v v_ff (m,).

        Both are constant once the reference is at rest, so they are cached then.
        """
        ref = self.reference
        at_rest = t >= ref.end_time()
        if at_rest and self._ff_cache is not None and self._ff_cache[0] == ref.version:
            return self._ff_cache[1], self._ff_cache[2]
        qp = self.qp
        samples = ref.sample(t, self.settings.dt, qp.N)
        x_ref, u_ref = self._ref_x, self._ref_u  # views into self._ref
        x_ref[:, 0:3] = samples.position
        x_ref[:, 3:6] = samples.velocity
        np.multiply(self._sway_gain, samples.acceleration[:, :2], out=x_ref[:, 6:8])
        np.multiply(self._sway_gain, samples.jerk[:, :2], out=x_ref[:, 8:10])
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
    def prepare(self, settings: ControllerSettings) -> Tuning:
        """Build everything a re-tune needs; pure and slow (tens of ms), so call it
        outside the control loop and hand the result to :meth:`apply`."""
        qp = CondensedQP(self.plant, settings)
        same_shape = qp.A.shape == self.qp.A.shape and qp.A.nnz == self.qp.A.nnz
        solver = None if same_shape else self._new_solver(qp, settings)
        estimator = (
            DisturbanceEstimator(self.plant, settings) if settings.estimator.enabled else None
        )
        return Tuning(settings, qp, estimator, solver)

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
        self.settings = tuning.settings
        self.reference.retune(
            tuning.settings.reference,
            tuning.settings.limits,
            self._horizontal_accel_cap(tuning.settings),
        )

    def retune(self, settings: ControllerSettings) -> None:
        """:meth:`prepare` then :meth:`apply`, for library use between steps."""
        self.apply(self.prepare(settings))

    def _horizontal_accel_cap(self, settings: ControllerSettings) -> float:
        """The reference's horizontal acceleration cap, m/s²: the smaller of 90 % of
        g·sin(sway limit), whose feed-forward sway l·a/g stays inside the limit, and
        80 % of the horizontal force headroom over the total mass, so the reference
        never asks for more than the MPC may give (the rest is for feedback)."""
        lim = settings.limits
        headroom = min(-lim.force_min[0], lim.force_max[0], -lim.force_min[1], lim.force_max[1])
        by_force = 0.8 * max(headroom, 0.0) / self.plant.total_mass
        by_sway = 0.9 * self.plant.g * np.sin(np.radians(lim.sway_deg))
        return min(by_sway, by_force)

    @staticmethod
    def _new_solver(qp: CondensedQP, settings: ControllerSettings) -> QPSolver:
        return QPSolver(qp.P, qp.q, qp.A, qp.l0, qp.u0, osqp_settings(settings.solver, settings.dt))


__all__ = ["AntiSwayController", "StepStats", "TargetError", "Tuning", "osqp_settings"]
