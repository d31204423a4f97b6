"""The hoisting crane's benchmark peers: an IPOPT NMPC and ZVD shaping designed for the
start length, each a :class:`~bench.shaping.TargetLaw` (``set_target``, ``step(t, y) -> u``).

Both follow the load's **plain Ruckig path** (:func:`plain_load_reference`: the load's
position in the world frame, the trolley at z = 0, the load at z = −L below it at rest,
planned with controller/hoist_plan.py's ``DEFAULT_MOVE`` limits and no smoothing), as the
fixed-rope peers follow the plain end-effector path. State and input are model/hoist.py's:
``x = [x_T, y_T, L, ẋ_T, ẏ_T, L̇, x_AB, y_AB, ẋ_AB, ẏ_AB]`` (10,), ``u = [F_x, F_y, F_w]``
N (F_w the winch's generalised force on L, positive pays out).

:class:`HoistNMPC` is the NMPC a user would write with CasADi's ``Opti`` and IPOPT (the
do-mpc/acados way), posed once and re-solved every control period:

* **Model**: model/hoist.py's nonlinear dynamics with the model's parameters (no load
  force), multiple shooting with one RK4 step (:func:`rk4_step`) per interval, the input
  held over it.
* **Horizon**: ``intervals`` = 25 intervals of 0.06 s, 1.5 s of preview: about half the
  sway period on the longest rope of the bench's moves (2π√(L/g) = 2.84 s at 2 m, 1.79 s
  at 0.8 m), as bench/nmpc.py's 1 s is half the 1 m crane's. One RK4 step of 0.06 s is
  within ~1e-5 of the flow on the shortest rope (ω·h = 0.27 at 0.5 m). A solve takes
  ~0.12 s on an idle machine here (5–6 IPOPT iterations of ~20 ms), 1.25× what 20 × 0.05 s
  takes on the same crane.
* **Reference**: the plain load path sampled at the stage times t + k·h, made a state
  with the trolley under the load and the rope at the length that puts the load at the
  path's height: ``x̄ = [c_x, c_y, −c_z, ċ_x, ċ_y, −ċ_z, 0, 0, 0, 0]``, and a force
  reference that carries the two masses along it with the load hanging straight:
  ``ū = [(m_t+m_s) c̈_x, (m_t+m_s) c̈_y, −(m_w+m_s) c̈_z − m_s g]`` (m_w L̈ = F_w + T with
  T = m_s (g + c̈_z), L̈ = −c̈_z).
* **Cost**: per stage the state error on diag(position (x_T, y_T, L), velocity, sway,
  sway rate), the force error from ū on ``force`` and the change of force from one
  interval to the next (the first from the force last applied) on ``force_rate``·(dt/h)²,
  bench/nmpc.py's pricing; the weights are config/hanging.yaml's crane's
  (:data:`WEIGHTS`, controller.settings.Weights). Terminal cost
  (x_N − x̄_N)ᵀ P (x_N − x̄_N), P the DARE solution of the crane linearised at rest at the
  target's rope length and discretised at h (the LQR's cost beyond the horizon),
  recomputed when the target changes.
* **Constraints** (hard): the force box |F_x|, |F_y| ≤ ``trolley_force_max``, |F_w| ≤
  ``winch_force_max`` (controller/hoist_plan.py's ``HoistLimits``) on every input; the rope
  length in [length_min, length_max] on stages 1..N; the rope's tension (model/hoist.py's
  ``tension`` of the stage's state and input) ≥ ``MIN_TENSION_FRACTION``·m_s·g on stages
  0..N−1 (controller/hoist_plan.py's floor, the plan's: the rope only pulls). The force
  returned is clipped to the box (IPOPT's bound relaxation, ~1e-8) and the largest excess
  kept in :attr:`HoistNMPC.force_excess`.
* **Solver**: IPOPT, exact Hessian, the NLP expanded to SX, quiet, ``max_iter`` = 100.
* **Warm start**: the last solution as it was, unshifted, its first state replaced by the
  measured one: do-mpc's and acados' default (shifting is the user's own code). A failed
  solve (not ``Solve_Succeeded`` / ``Solved_To_Acceptable_Level``) applies the last good
  solution's input for the time since it was solved (before any, ū's first) and counts a
  failure.

:class:`HoistZVD` is input shaping on the same path: the trolley's reference is the plain
path's x and y convolved with a ZVD shaper designed for the sway period at the rope length
where each move starts (:class:`StartLengthZVD`), the winch's the plain path's length
−c_z, unshaped; stiff servos track both (bench/shaping.py's ``ServoPD``: the reference's
force plus a critically damped PD at ``SERVO_RATIO``·√(g/length_min), stiff against the
sway on the shortest rope the winch reaches; on the winch the load's weight fed forward).
Exact at a constant length; when the length changes during the move, the period it was
designed for is not the one the load swings at, the textbook failure.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import scipy.linalg

from bench.nmpc import rk4_step, solve_recorded, use_ipopt
from bench.shaping import (
    SERVO_DAMPING,
    SERVO_RATIO,
    ShapedReference,
    TargetLaw,
    zvd,
)
from controller.hoist_plan import DEFAULT_MOVE, MIN_TENSION_FRACTION, HoistLimits
from controller.reference import Reference, ReferenceSamples
from controller.settings import Limits, ReferenceLimits, Weights
from model import NU, NX, POS, VEL
from model.hoist import HoistParams, HoistPlant, hoist_functions
from model.linear import zoh

#: The index of the rope length L in the state.
LENGTH = 2
#: Shooting intervals and their length, s (module docstring: 1.5 s of preview).
INTERVALS = 25
INTERVAL_S = 0.06
#: IPOPT's iteration cap per solve (a warm-started solve takes a handful).
MAX_ITER = 100
#: The NMPC's weights: config/hanging.yaml's crane's, position per (x_T, y_T, L).
WEIGHTS = Weights(
    position=(300.0, 300.0, 300.0),
    velocity=(10.0, 10.0, 10.0),
    sway=1000.0,
    sway_rate=100.0,
    force=1e-3,
    force_rate=1e-2,
)


def plain_load_reference(
    params: HoistParams, start, move: ReferenceLimits = DEFAULT_MOVE, t: float = 0.0
) -> Reference:
    """The load's plain Ruckig path (no smoothing, no caps), at rest at ``start`` (3,) m at
    t s. Its box is the winch's range in z (−length_max ≤ z ≤ −length_min at rest), open in
    x and y, so a target the winch cannot hang at is refused (TargetError naming z)."""
    workspace = Limits(
        workspace_min=(-math.inf, -math.inf, -params.length_max),
        workspace_max=(math.inf, math.inf, -params.length_min),
    )
    return Reference(move, workspace, start, t)


def load_state_reference(ref: ReferenceSamples) -> np.ndarray:
    """x̄ (n, 10) along the load's path samples (n, 3 each): the trolley under the load, the
    rope as long as the load is deep, no sway: [c_x, c_y, −c_z, ċ_x, ċ_y, −ċ_z, 0, 0, 0, 0]."""
    x = np.zeros((ref.position.shape[0], NX))
    x[:, POS] = ref.position * [1.0, 1.0, -1.0]
    x[:, VEL] = ref.velocity * [1.0, 1.0, -1.0]
    return x


def hanging_forces(params: HoistParams, acceleration) -> np.ndarray:
    """ū (n, 3) N that carries the load along a path of ``acceleration`` c̈ (n, 3) m/s²
    hanging straight under the trolley: [(m_t+m_s) c̈_x, (m_t+m_s) c̈_y, −(m_w+m_s) c̈_z −
    m_s g] (module docstring)."""
    a = np.atleast_2d(np.asarray(acceleration, dtype=float))
    u = np.empty_like(a)
    u[:, :2] = (params.m_t + params.m_s) * a[:, :2]
    u[:, 2] = -(params.m_w + params.m_s) * a[:, 2] - params.m_s * params.g
    return u


def force_box(limits: HoistLimits) -> tuple[np.ndarray, np.ndarray]:
    """The bounds (lower (3,), upper (3,)) N on [F_x, F_y, F_w]."""
    upper = np.array([limits.trolley_force_max, limits.trolley_force_max, limits.winch_force_max])
    return -upper, upper


class HoistNMPC(TargetLaw):
    """Nonlinear MPC of the hoisting crane with CasADi's Opti and IPOPT (module docstring).

    Args:
        params: the model's crane (masses, g, the winch's range).
        limits: the force limits.
        start: where the load rests at the start, (3,) m (z = −L).
        dt: the control period, s (prices the force rate as per period).
        move: the load path's per-axis limits.
        weights: the cost's weights.
        intervals: shooting intervals N.
        interval: their length h, s.
        max_iter: IPOPT's iteration cap per solve.

    Attributes:
        solve_s: per step, the wall time of ``opti.solve()``, s.
        iterations: per step, IPOPT's iteration count.
        statuses: per step, IPOPT's return status.
        failures: solves that did not succeed.
        force_excess: the largest amount, N, by which a returned first input left the box
            before clipping.
        tension_min: the tension floor of the stages, N.
    """

    def __init__(
        self,
        params: HoistParams,
        limits: HoistLimits,
        start,
        dt: float,
        move: ReferenceLimits = DEFAULT_MOVE,
        weights: Weights = WEIGHTS,
        intervals: int = INTERVALS,
        interval: float = INTERVAL_S,
        max_iter: int = MAX_ITER,
    ):
        super().__init__(plain_load_reference(params, start, move))
        self.params = params
        self.N, self.h = intervals, interval
        self._p = ca.DM(params.as_vector())
        self._force_min, self._force_max = force_box(limits)
        self.tension_min = MIN_TENSION_FRACTION * params.m_s * params.g
        w = weights
        self._q = np.array([*w.position, *w.velocity, w.sway, w.sway, w.sway_rate, w.sway_rate])
        self._r = np.full(NU, w.force)
        s = np.full(NU, w.force_rate * (dt / interval) ** 2)

        N, F = intervals, rk4_step("hoist", interval)
        tension = hoist_functions().tension
        opti = ca.Opti()
        X, U = opti.variable(NX, N + 1), opti.variable(NU, N)
        x0, u_last = opti.parameter(NX), opti.parameter(NU)
        x_ref, u_ref = opti.parameter(NX, N + 1), opti.parameter(NU, N)
        P = opti.parameter(NX, NX)
        Q, R, S = (ca.DM(np.diag(v)) for v in (self._q, self._r, s))
        cost = 0
        for k in range(N):
            e, eu = X[:, k] - x_ref[:, k], U[:, k] - u_ref[:, k]
            du = U[:, k] - (u_last if k == 0 else U[:, k - 1])
            cost += ca.bilin(Q, e, e) + ca.bilin(R, eu, eu) + ca.bilin(S, du, du)
        e_N = X[:, N] - x_ref[:, N]
        opti.minimize(cost + ca.bilin(P, e_N, e_N))
        opti.subject_to(X[:, 0] == x0)
        for k in range(N):
            opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], self._p))
            opti.subject_to(tension(X[:, k], U[:, k], ca.DM.zeros(3), self._p) >= self.tension_min)
        opti.subject_to(
            opti.bounded(ca.repmat(self._force_min, 1, N), U, ca.repmat(self._force_max, 1, N))
        )
        opti.subject_to(opti.bounded(params.length_min, X[LENGTH, 1:], params.length_max))
        use_ipopt(opti, max_iter)
        self.opti = opti
        self._X, self._U = X, U
        self._x0, self._u_last, self._x_ref, self._u_ref, self._P = x0, u_last, x_ref, u_ref, P

        self._terminal: tuple[float, np.ndarray] | None = None  # (rope length, P)
        self._solution: tuple[float, np.ndarray, np.ndarray] | None = None  # t, X, U solved
        self._u_applied = hanging_forces(params, np.zeros(3))[0]
        self.solve_s: list[float] = []
        self.iterations: list[int] = []
        self.statuses: list[str] = []
        self.failures = 0
        self.force_excess = 0.0

    def terminal_weight(self, length: float) -> np.ndarray:
        """P (10, 10): the DARE solution of the crane at rest on a rope ``length`` m long,
        linearised and discretised at the interval h, with the stage weights."""
        x = np.zeros(NX)
        x[LENGTH] = length
        u = hanging_forces(self.params, np.zeros(3))[0]
        A, B = zoh(*HoistPlant(self.params).linearize(x, u), self.h)
        P = scipy.linalg.solve_discrete_are(A, B, np.diag(self._q), np.diag(self._r))
        return 0.5 * (P + P.T)

    def _terminal_weight(self) -> np.ndarray:
        """P at the target's rope length, recomputed when that length changes."""
        length = -float(self.reference.target[2])
        if self._terminal is None or self._terminal[0] != length:
            self._terminal = (length, self.terminal_weight(length))
        return self._terminal[1]

    def step(self, t: float, y) -> np.ndarray:
        """The force (3,) N at t s for the samples y (the newest of each channel)."""
        self._start(t)
        x = np.array(self._seen(y), dtype=float)
        ref = self.reference.sample(t, self.h, self.N)
        u_ref = hanging_forces(self.params, ref.acceleration[: self.N]).T
        if self._solution is None:
            X0, U0 = np.tile(x[:, None], (1, self.N + 1)), u_ref
        else:
            X0, U0 = self._solution[1].copy(), self._solution[2]
            X0[:, 0] = x
        opti = self.opti
        opti.set_value(self._x0, x)
        opti.set_value(self._u_last, self._u_applied)
        opti.set_value(self._x_ref, load_state_reference(ref).T)
        opti.set_value(self._u_ref, u_ref)
        opti.set_value(self._P, self._terminal_weight())
        opti.set_initial(self._X, X0)
        opti.set_initial(self._U, U0)
        solution = solve_recorded(self, opti, self._X, self._U)
        if solution is not None:
            self._solution = (t, *solution)
            u = solution[1][:, 0]
        else:
            if self._solution is None:
                u = u_ref[:, 0]
            else:
                t_s, _, Us = self._solution
                u = Us[:, min(int((t - t_s) / self.h + 1e-9), self.N - 1)]
        excess = np.maximum(u - self._force_max, self._force_min - u).max()
        self.force_excess = max(self.force_excess, float(excess))
        u = np.clip(u, self._force_min, self._force_max)
        self._u_applied = u
        return u


class StartLengthZVD:
    """The load's plain path with its x and y convolved with a ZVD shaper designed, at each
    move's start, for the sway period 2π√(L/g) on the rope length L = −c_z there; z is the
    plain path's. ``at`` and ``end_time`` as ``controller.Reference``'s; a move starts only
    at rest (the shaped path's end), as :class:`bench.shaping.ShapedReference`'s.

    Args:
        plain: the load's plain path (:func:`plain_load_reference`).
        g: gravitational acceleration, m/s².
    """

    def __init__(self, plain: Reference, g: float):
        self.plain, self._g = plain, g
        self._shaped = ShapedReference(plain, None)

    def end_time(self) -> float:
        """When the shaped path arrives at rest, s."""
        return self._shaped.end_time()

    def set_target(self, t: float, position, limits: ReferenceLimits | None = None) -> float:
        """Start a move to ``position`` (3,) m at t s, shaped for the rope length now;
        returns the shaped move's duration, s. ValueError before the last move ended."""
        length = -float(self.plain.at(t)[0][2])
        self._shaped.set_target(t, position, limits)  # checks it is at rest, plans the path
        self._shaped = ShapedReference(self.plain, zvd(math.sqrt(self._g / length)))
        return self._shaped.end_time() - t

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The load's (position, velocity, acceleration), (3,) each, at t s: x, y shaped."""
        shaped, plain = self._shaped.at(t), self.plain.at(t)
        for s, p in zip(shaped, plain, strict=True):
            s[2] = p[2]
        return shaped


class HoistZVD(TargetLaw):
    """Stiff servos on the trolley and the winch following :class:`StartLengthZVD`'s path
    (module docstring); the sway is not fed back.

    Args:
        params: the model's crane (masses, g, the winch's range).
        limits: the force limits.
        start: where the load rests at the start, (3,) m.
        move: the load path's per-axis limits.
    """

    def __init__(
        self,
        params: HoistParams,
        limits: HoistLimits,
        start,
        move: ReferenceLimits = DEFAULT_MOVE,
    ):
        super().__init__(StartLengthZVD(plain_load_reference(params, start, move), params.g))
        self.omega_n = SERVO_RATIO * math.sqrt(params.g / params.length_min)
        self.masses = np.array(
            [params.m_t + params.m_s, params.m_t + params.m_s, params.m_w + params.m_s]
        )
        self.kp = self.masses * self.omega_n**2
        self.kd = 2 * SERVO_DAMPING * self.masses * self.omega_n
        self._weight = np.array([0.0, 0.0, -params.m_s * params.g])
        self._force_min, self._force_max = force_box(limits)

    def step(self, t: float, y) -> np.ndarray:
        """The force (3,) N at t s for the samples y: the trolley's and winch's encoders."""
        self._start(t)
        x = self._seen(y)
        flip = np.array([1.0, 1.0, -1.0])  # the load's z to the rope length L = −z
        p, v, a = (flip * d for d in self.reference.at(t))
        u = self.masses * a + self.kp * (p - x[POS]) + self.kd * (v - x[VEL]) + self._weight
        return np.clip(u, self._force_min, self._force_max)
