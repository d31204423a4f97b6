"""The hoisting crane: a trolley moving in x and y at a fixed height, and a winch paying the
rope out and in, derived from its Lagrangian with CasADi in the style of model/plant.py.

Generalised coordinates ``q = [x_T, y_T, L, x_AB, y_AB]``: the trolley's (rope sheave's)
position, the rope length and the load's horizontal offset from the trolley. The load B sits
at ``r_B = [x_T + x_AB, y_T + y_AB, z_AB]`` with ``z_AB = −sqrt(L² − x_AB² − y_AB²)`` (the
trolley's height is constant, taken as 0). The state is
``x = [x_T, y_T, L, ẋ_T, ẏ_T, L̇, x_AB, y_AB, ẋ_AB, ẏ_AB]`` (10,): the fixed plant's layout
with z_A replaced by L, so model.geometry's POS/VEL/SWAY/SWAY_RATE slices index it the same
way. The input ``u = [F_x, F_y, F_w]`` N is the trolley's drive forces and the winch's force
on the rope coordinate L (positive pays out: the generalised force on L, doing work F_w L̇).
An optional force ``f_s`` (3,) N, world frame, acts on the load. Parameters
``p = [m_t, m_w, m_s, g]`` (:class:`HoistParams`).

    T = ½ m_t (ẋ_T² + ẏ_T²) + ½ m_w L̇² + ½ m_s |ṙ_B|²,   V = m_s g z_B
    M(q) q̈ + C(q, q̇) = [F_x, F_y, F_w, 0, 0] + J_B(q)ᵀ f_s

with ``M = ∂²T/∂q̇²``, ``C = (∂/∂q ∂T/∂q̇) q̇ − ∂(T − V)/∂q`` and ``J_B = ∂r_B/∂q``.

The rope's tension T_rope (N) is the constraint force of |r_B − r_T| = L. It pulls the load
towards the trolley, the trolley towards the load and the drum round in the paying-out sense
(a hanging load unwinds a free drum): ``m_w L̈ = F_w + T_rope``, so a winch holding a hanging
load at rest pulls in, F_w = −m_s g. The model treats the rope as a rod: a negative tension
(slack rope, e.g. the winch paying out faster than the load can fall) is not prevented here;
the sim reports it as a fault and the planner/MPC constrain it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from numbers import Real

import casadi as ca
import numpy as np

from model.geometry import NU, NX, SWAY, sphere_position
from model.params import SettingsError
from model.plant import (
    DOMAIN_MARGIN,
    DomainError,
    checked_vector,
    q_qdot,
    state_of,
    state_space_functions,
)

#: The rope length L, m, and its rate L̇, m/s, in the state: where the fixed plant has z_A and
#: ż_A (model.geometry's POS and VEL slices hold [x_T, y_T, L] and [ẋ_T, ẏ_T, L̇]).
LENGTH = 2
LENGTH_RATE = 5


@dataclass(frozen=True)
class HoistParams:
    """A lab-scale overhead crane: a 10 kg trolley, a winch whose drum (J_drum / r²) weighs
    1 kg referred to the rope, a 1 kg load on 0.3 m to 2 m of rope.

    Attributes:
        m_t: trolley mass, kg (finite, > 0).
        m_w: winch inertia referred to the rope, J_drum / r², kg (finite, > 0).
        m_s: load mass, kg (finite, > 0).
        g: gravitational acceleration, m/s² (finite, > 0).
        length_min: shortest rope the winch reaches, m (finite, > 0).
        length_max: longest rope the winch reaches, m (finite, > length_min). The range is
            the winch's travel, for the planner and the sim; the model holds for any L > 0.
    """

    m_t: float = 10.0
    m_w: float = 1.0
    m_s: float = 1.0
    g: float = 9.81
    length_min: float = 0.3
    length_max: float = 2.0

    def __post_init__(self) -> None:
        for name in ("m_t", "m_w", "m_s", "g", "length_min", "length_max"):
            value = getattr(self, name)
            if not (isinstance(value, Real) and math.isfinite(value) and value > 0):
                raise SettingsError(name, value, "must be a finite number > 0")
        if not self.length_max > self.length_min:
            raise SettingsError(
                "length_max", self.length_max, f"must be > length_min = {self.length_min}"
            )

    @property
    def winch_hold(self) -> float:
        """The winch force F_w that holds the load hanging at rest, N: −m_s g (it pulls in)."""
        return -self.m_s * self.g

    def as_vector(self) -> list[float]:
        """[m_t, m_w, m_s, g], the parameter vector the CasADi functions take."""
        return [self.m_t, self.m_w, self.m_s, self.g]


@dataclass(frozen=True)
class HoistFunctions:
    """The hoisting crane's CasADi Functions; ``p = [m_t, m_w, m_s, g]``.

    Attributes:
        mass_matrix: (q[5], p[4]) -> M (5, 5).
        bias: (q[5], qdot[5], p[4]) -> C (5,).
        load_jacobian: (q[5]) -> J_B = ∂r_B/∂q (3, 5).
        load_position: (q[5]) -> r_B (3,), m.
        dynamics: (x[10], u[3], f_s[3], p[4]) -> ẋ (10,).
        tension: (x[10], u[3], f_s[3], p[4]) -> T_rope, N; negative is a slack rope.
        energy: (x[10], p[4]) -> T + V, J (potential zero at the trolley's height).
        jacobians: (x[10], u[3], f_s[3], p[4]) -> (∂ẋ/∂x (10,10), ∂ẋ/∂u (10,3), ∂ẋ/∂f_s (10,3)).
    """

    mass_matrix: ca.Function
    bias: ca.Function
    load_jacobian: ca.Function
    load_position: ca.Function
    dynamics: ca.Function
    tension: ca.Function
    energy: ca.Function
    jacobians: ca.Function


@cache
def hoist_functions() -> HoistFunctions:
    """Derive the hoisting crane's equations of motion symbolically, once."""
    q = ca.SX.sym("q", 5)
    qd = ca.SX.sym("qd", 5)
    p = ca.SX.sym("p", 4)
    m_t, m_w, m_s, g = p[0], p[1], p[2], p[3]
    length = q[2]
    z_ab = -ca.sqrt(length**2 - q[3] ** 2 - q[4] ** 2)
    r_b = ca.vertcat(q[0] + q[3], q[1] + q[4], z_ab)
    v_b = ca.jtimes(r_b, q, qd)
    kinetic = 0.5 * m_t * ca.sumsqr(qd[:2]) + 0.5 * m_w * qd[2] ** 2 + 0.5 * m_s * ca.sumsqr(v_b)
    potential = m_s * g * r_b[2]
    mass = ca.hessian(kinetic, qd)[0]
    momentum = ca.gradient(kinetic, qd)
    bias = ca.jtimes(momentum, q, qd) - ca.gradient(kinetic - potential, q)
    j_b = ca.jacobian(r_b, q)

    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    f_s = ca.SX.sym("f_s", 3)
    qx, qdx = q_qdot(x)
    mass_x, bias_x, j_b_x, v_b_x, r_b_x, energy = ca.substitute(
        [mass, bias, j_b, v_b, r_b, kinetic + potential], [q, qd], [qx, qdx]
    )
    qdd = ca.solve(mass_x, ca.vertcat(u, 0, 0) + j_b_x.T @ f_s - bias_x)
    xdot = state_of(qdx, qdd)
    # The load's Newton equation along the rope: m_s r̈_B = m_s g_vec + f_s − T_rope ê.
    a_b = j_b_x @ qdd + ca.jtimes(v_b_x, qx, qdx)
    e_hat = (r_b_x - ca.vertcat(qx[0], qx[1], 0)) / qx[2]
    tension = -ca.dot(e_hat, m_s * a_b - m_s * ca.vertcat(0, 0, -g) - f_s)

    return HoistFunctions(
        mass_matrix=ca.Function("mass_matrix", [q, p], [mass], ["q", "p"], ["M"]),
        bias=ca.Function("bias", [q, qd, p], [bias], ["q", "qdot", "p"], ["C"]),
        load_jacobian=ca.Function("load_jacobian", [q], [j_b], ["q"], ["J_B"]),
        load_position=ca.Function("load_position", [q], [r_b], ["q"], ["r_B"]),
        tension=ca.Function("tension", [x, u, f_s, p], [tension], ["x", "u", "f_s", "p"], ["T"]),
        **state_space_functions(x, u, f_s, p, xdot, energy),
    )


class HoistPlant:
    """Numpy front end to the hoisting crane's equations for one parameter set.

    All methods take and return numpy arrays in SI units and raise :class:`DomainError` for
    a state whose rope length is not positive or whose rope is at or beyond horizontal, or
    ``ValueError`` for a wrongly sized or non-finite input.
    """

    def __init__(self, params: HoistParams):
        self.params = params
        self.functions = hoist_functions()
        self._p = np.array(params.as_vector())

    @staticmethod
    def check_rope(length: float, x_ab: float, y_ab: float) -> None:
        """Raise DomainError unless L > 0 and x_AB² + y_AB² < L² (with a tiny margin)."""
        if not length > 0:
            raise DomainError(f"rope length L = {length:.6g} m is not positive")
        r2 = x_ab * x_ab + y_ab * y_ab
        if not r2 < (DOMAIN_MARGIN * length) ** 2:
            raise DomainError(
                f"load offset sqrt(x_AB²+y_AB²) = {math.sqrt(r2):.6g} m is not below the rope "
                f"length L = {length:.6g} m: the rope is horizontal or beyond, where the "
                "coordinates are singular"
            )

    def _state(self, x) -> np.ndarray:
        x = checked_vector(x, NX, "x")
        self.check_rope(x[LENGTH], *x[SWAY])
        return x

    def _args(self, x, u, f_s):
        f_s = np.zeros(3) if f_s is None else checked_vector(f_s, 3, "f_s")
        return self._state(x), checked_vector(u, NU, "u"), f_s, self._p

    def dynamics(self, x, u, f_s=None) -> np.ndarray:
        """ẋ (10,) for state x (10,), input u = [F_x, F_y, F_w] (3,) N, load force f_s (3,) N."""
        return np.array(self.functions.dynamics(*self._args(x, u, f_s))).reshape(-1)

    def tension(self, x, u, f_s=None) -> float:
        """The rope's tension, N, along the motion ``dynamics`` gives; negative is slack."""
        return float(self.functions.tension(*self._args(x, u, f_s)))

    def energy(self, x) -> float:
        """Kinetic plus potential energy, J (potential zero at the trolley's height)."""
        return float(self.functions.energy(self._state(x), self._p))

    def linearize(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """Continuous Jacobians (A (10,10), B (10,3)) of ``dynamics`` at (x, u), f_s = 0."""
        A, B, _ = self.functions.jacobians(*self._args(x, u, None))
        return np.array(A), np.array(B)


def load_position(x) -> np.ndarray:
    """The load's position r_B (..., 3), m, of states x (..., 10): the trolley at height 0,
    the load hanging on the rope of x[LENGTH] (model.geometry.sphere_position)."""
    hung = np.array(x, dtype=float, copy=True)
    length = hung[..., LENGTH].copy()
    hung[..., LENGTH] = 0.0  # the pivot's height; the length goes in below
    return sphere_position(hung, length, -1.0)
