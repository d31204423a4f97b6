"""The nonlinear MPC a user would write with CasADi's ``Opti`` and IPOPT: a benchmark peer.

:class:`NMPCPeer` is a baseline law like bench/shaping.py's ``ServoPD`` (a
:class:`~bench.shaping.TargetLaw`: ``set_target``, ``step(t, y) -> force``, the state read
through ``NewestSamples``), so it plugs into ``antisway.closed_loop.run_loop`` and the
quality benchmark's loops. The problem, posed once with ``casadi.Opti`` and re-solved at
every control period (receding horizon):

* **Model**: the *nonlinear* plant, ``model.casadi_functions(configuration).dynamics``
  with the model's parameters ``cfg.plant`` (no sphere force), discretised by multiple
  shooting: one RK4 step per interval of ``interval`` s, the input held over it.
* **Horizon**: ``intervals`` = 20 intervals of 0.05 s, 1 s of preview. That is about half
  the sway period of the 1 m crane (2π√(l/g) = 2.0 s on a motion-driven trolley, 1.64 s
  force-driven), a little more than the controller's own 40 × 20 ms (0.8 s), what a
  user picks so the optimiser sees the load swing back within the horizon; at 0.05 s (ω·h = 0.19)
  one RK4 step is a few µm (µm/s) off the exact flow per interval at the move's speeds,
  and 20 intervals keep the NLP small (270 variables). The control law runs every
  ``cfg.controller.dt`` and applies the first input (zero-order hold); when that period
  is shorter than the interval (the crane's 20 ms), it re-solves every period anyway
  with the stage times t + k·h, so its step time is measured, not assumed.
* **Cost**: the plain Ruckig reference (``bench.shaping.plain_reference``, as
  ``ServoPD`` tracks) sampled at the stage times and made a state reference by
  ``bench.peers.state_reference`` (end-effector position and velocity, the
  feed-forward sway sign·(l/g)·a and its rate sign·(l/g)·jerk), with the controller's
  weights per stage: ``position``, ``velocity``, ``sway``, ``sway_rate`` on the state
  error, ``force`` on the force's error from the weight-compensating feed-forward
  u_op + (m_e+m_s)·a, and ``force_rate`` on the change from one interval's force to
  the next (the first from the force last applied), scaled by (dt/h)² so that it
  prices the force's rate of change (N/s) as the controller's does per period.
  Terminal cost: (x_N − x̄_N)ᵀ P (x_N − x̄_N) with P the DARE solution of the plant
  linearised at rest and discretised at h with the same Q and R (the infinite-horizon
  cost of the LQR beyond the horizon, as bench/peers.py's ``TrackingProblem``).
* **Constraints**: the force box ``limits.force_min``/``force_max`` on every input
  (hard), the sway limit as |x_AB|, |y_AB| ≤ l·sin(``limits.sway_deg``) on stages 1..N
  (hard). IPOPT may leave a bound ~1e-8 relative outside (its ``bound_relax_factor``):
  the force returned is clipped to the box and the largest excess kept in
  :attr:`NMPCPeer.force_excess`.
* **Solver**: IPOPT through ``opti.solver("ipopt", ...)``, exact Hessian, the NLP
  expanded to SX (``expand``: the usual way to make Opti fast), quiet, at most
  ``max_iter`` iterations. The Hessian of the Lagrangian dominates a solve (the plant's
  symbolic 5×5 solve through RK4: ~40k SX instructions per interval). Measured on the
  crane's move: without ``expand`` a solve is ~1.4× slower; with IPOPT's limited-memory
  Hessian it does not converge in 100 iterations; CasADi's ``jit`` writes ~29 MB of C
  that the compiler had not built after 5 minutes. So none of those.
* **Warm start**: the last solution shifted by the time since it was computed (states
  interpolated, inputs held, the last held past the end), primal only (IPOPT's
  ``warm_start_init_point`` with the last multipliers took 4 iterations instead of 6
  in a trial; left out, as the plain user's). When IPOPT does not return
  ``Solve_Succeeded`` or ``Solved_To_Acceptable_Level`` the step applies that shifted
  solution's input now (its next input), counts a failure and keeps the last good
  solution for the next warm start. The first solve also builds the solver (the SX
  expansion and its derivatives, ~2 s).

Per step, :attr:`NMPCPeer.solve_s` (the ``opti.solve()`` call's wall time, s, by
``time.perf_counter``), :attr:`NMPCPeer.iterations` (IPOPT's) and :attr:`NMPCPeer.statuses`
record what it did; :attr:`NMPCPeer.failures` counts the failed solves.
"""

from __future__ import annotations

import time
from functools import cache

import casadi as ca
import numpy as np
import scipy.linalg

from antisway.config import Config
from bench.peers import state_reference
from bench.shaping import TargetLaw, plain_reference
from model import NU, NX, SWAY, Plant
from model.kinds import PlantKind, derived
from model.linear import zoh

#: Shooting intervals and their length, s (module docstring: 1 s of preview).
INTERVALS = 20
INTERVAL_S = 0.05
#: IPOPT's iteration cap per solve (a warm-started solve takes a handful).
MAX_ITER = 100
#: IPOPT's return statuses that count as solved.
SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@cache
def rk4_step(kind: PlantKind, h: float, substeps: int = 1) -> ca.Function:
    """One shooting interval of a plant of ``kind`` (model/kinds.py: the poles' or the
    hoisting crane's): ``substeps`` classical RK4 steps of its nonlinear dynamics over ``h``
    s, (x (10,), u (3,) N held, p (4,): its params' ``as_vector()``) -> x after h, no load
    force."""
    f = derived(kind).dynamics
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", 4)
    f_s = ca.DM.zeros(3)
    dt = h / substeps
    xi = x
    for _ in range(substeps):
        k1 = f(xi, u, f_s, p)
        k2 = f(xi + dt / 2 * k1, u, f_s, p)
        k3 = f(xi + dt / 2 * k2, u, f_s, p)
        k4 = f(xi + dt * k3, u, f_s, p)
        xi = xi + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(f"rk4_interval_{kind}", [x, u, p], [xi], ["x", "u", "p"], ["x_next"])


def use_ipopt(opti: ca.Opti, max_iter: int) -> None:
    """Solve ``opti`` with IPOPT as a user would: the problem expanded to SX (the usual way
    to make Opti fast), quiet, at most ``max_iter`` iterations per solve."""
    opti.solver(
        "ipopt",
        {"expand": True, "print_time": False},
        {"print_level": 0, "sb": "yes", "max_iter": max_iter},
    )


def solve_recorded(law, opti: ca.Opti, X, U) -> tuple[np.ndarray, np.ndarray] | None:
    """Solve ``opti`` and record on ``law`` (its ``solve_s``, ``iterations``, ``statuses``
    and ``failures``) the solve's wall time, s, IPOPT's iterations and return status; the
    solution's states X (nx, N+1) and inputs U (nu, N), or None when IPOPT did not succeed
    (counted in ``failures``)."""
    start = time.perf_counter()
    try:
        sol = opti.solve()
    except RuntimeError:  # Opti raises when IPOPT does not succeed
        sol = None
    law.solve_s.append(time.perf_counter() - start)
    stats = opti.stats()
    status = str(stats.get("return_status", "unknown"))
    law.iterations.append(int(stats.get("iter_count", 0)))
    law.statuses.append(status)
    if sol is None or status not in SOLVED:
        law.failures += 1
        return None
    return np.array(sol.value(X)).reshape(X.shape), np.array(sol.value(U)).reshape(U.shape)


class NMPCPeer(TargetLaw):
    """Nonlinear MPC with CasADi's Opti and IPOPT (module docstring).

    Args:
        cfg: the model's plant ``cfg.plant`` and the controller's settings (dt, weights,
            limits, reference limits).
        intervals: shooting intervals N.
        interval: their length h, s.
        max_iter: IPOPT's iteration cap per solve.

    Attributes:
        discrete: the shooting interval's map (x, u) -> x after h (:func:`rk4_step`).
        solve_s: per step, the wall time of ``opti.solve()``, s.
        iterations: per step, IPOPT's iteration count.
        statuses: per step, IPOPT's return status.
        failures: solves that did not succeed (their step applied the shifted plan).
        force_excess: the largest amount, N, by which a returned first input left the
            force box before clipping (IPOPT's bound relaxation).
    """

    def __init__(
        self,
        cfg: Config,
        intervals: int = INTERVALS,
        interval: float = INTERVAL_S,
        max_iter: int = MAX_ITER,
    ):
        super().__init__(plain_reference(cfg))
        plant, settings = cfg.plant, cfg.controller
        self.plant = plant
        self.N, self.h, self.dt = intervals, interval, settings.dt
        self._mass = plant.total_mass
        self._u_op = np.array([0.0, 0.0, plant.total_mass * plant.g])
        lim = settings.limits
        self._force_min = np.asarray(lim.force_min, dtype=float)
        self._force_max = np.asarray(lim.force_max, dtype=float)
        sway_max = plant.l * np.sin(np.radians(lim.sway_deg))

        w = settings.weights
        q = np.array([*w.position, *w.velocity, w.sway, w.sway, w.sway_rate, w.sway_rate])
        r = np.full(NU, w.force)
        s = np.full(NU, w.force_rate * (self.dt / interval) ** 2)
        A, B = zoh(*Plant(plant).linearize(), interval)
        P = scipy.linalg.solve_discrete_are(A, B, np.diag(q), np.diag(r))
        P = 0.5 * (P + P.T)
        self.weights = dict(Q=q, R=r, S=s, P=P)

        interval_map, p = rk4_step(plant.configuration, interval), ca.DM(plant.as_vector())
        self.discrete = lambda x, u: interval_map(x, u, p)
        N = intervals
        opti = ca.Opti()
        X = opti.variable(NX, N + 1)
        U = opti.variable(NU, N)
        x0 = opti.parameter(NX)
        x_ref = opti.parameter(NX, N + 1)
        u_ref = opti.parameter(NU, N)
        u_last = opti.parameter(NU)
        Q, R, S = (ca.DM(np.diag(v)) for v in (q, r, s))
        cost = 0
        for k in range(N):
            e = X[:, k] - x_ref[:, k]
            du = U[:, k] - (u_last if k == 0 else U[:, k - 1])
            eu = U[:, k] - u_ref[:, k]
            cost += ca.bilin(Q, e, e) + ca.bilin(R, eu, eu) + ca.bilin(S, du, du)
        e_N = X[:, N] - x_ref[:, N]
        cost += ca.bilin(ca.DM(P), e_N, e_N)
        opti.minimize(cost)
        opti.subject_to(X[:, 0] == x0)
        for k in range(N):
            opti.subject_to(X[:, k + 1] == self.discrete(X[:, k], U[:, k]))
        opti.subject_to(
            opti.bounded(ca.repmat(self._force_min, 1, N), U, ca.repmat(self._force_max, 1, N))
        )
        opti.subject_to(opti.bounded(-sway_max, X[SWAY.start : SWAY.stop, 1:], sway_max))
        use_ipopt(opti, max_iter)
        self.opti = opti
        self._X, self._U = X, U
        self._x0, self._x_ref, self._u_ref, self._u_last = x0, x_ref, u_ref, u_last

        self._plan: tuple[float, np.ndarray, np.ndarray] | None = None  # t, X, U solved
        self._u_applied = self._u_op.copy()
        self.solve_s: list[float] = []
        self.iterations: list[int] = []
        self.statuses: list[str] = []
        self.failures = 0
        self.force_excess = 0.0

    def _guess(self, t: float, x: np.ndarray, u_ref: np.ndarray):
        """The warm start (X (10, N+1), U (3, N)) at t s: the last solution shifted by the
        time since it was solved (states interpolated, inputs held, the end held), or the
        state held and the feed-forward force before the first solution."""
        if self._plan is None:
            X = np.tile(x[:, None], (1, self.N + 1))
            return X, u_ref.copy()
        t_s, Xs, Us = self._plan
        offset = (t - t_s) / self.h + np.arange(self.N + 1)  # in intervals of the plan
        grid = np.arange(self.N + 1)
        X = np.vstack([np.interp(offset, grid, row) for row in Xs])
        X[:, 0] = x
        U = Us[:, np.minimum(np.floor(offset[:-1] + 1e-9).astype(int), self.N - 1)]
        return X, U

    def step(self, t: float, y) -> np.ndarray:
        """The force (3,) N at t s for the samples y (the newest of each channel)."""
        self._start(t)
        x = np.array(self._seen(y), dtype=float)
        ref = self.reference.sample(t, self.h, self.N)
        x_ref = state_reference(self.plant, ref)
        u_ref = (self._u_op + self._mass * ref.acceleration[: self.N]).T
        X0, U0 = self._guess(t, x, u_ref)
        opti = self.opti
        opti.set_value(self._x0, x)
        opti.set_value(self._x_ref, x_ref.T)
        opti.set_value(self._u_ref, u_ref)
        opti.set_value(self._u_last, self._u_applied)
        opti.set_initial(self._X, X0)
        opti.set_initial(self._U, U0)
        solution = solve_recorded(self, opti, self._X, self._U)
        if solution is not None:
            self._plan = (t, *solution)
            u = solution[1][:, 0]
        else:
            u = U0[:, 0]
        excess = np.maximum(u - self._force_max, self._force_min - u).max()
        self.force_excess = max(self.force_excess, float(excess))
        u = np.clip(u, self._force_min, self._force_max)
        self._u_applied = u
        return u
