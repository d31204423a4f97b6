"""The pendulum-on-cartesian-mass plant, derived from its Lagrangian with CasADi.

Generalised coordinates ``q = [x_A, y_A, z_A, x_AB, y_AB]``: the end-effector
(pivot A) position and the sphere's horizontal offset from it. The sphere B sits
at ``A + [x_AB, y_AB, z_AB]`` with ``z_AB = s·sqrt(l² − x_AB² − y_AB²)``, ``s = +1``
for the inverted pole and ``s = −1`` for the hanging load: one derivation serves
both. The state is ``x = [q[:3], q̇[:3], q[3:], q̇[3:]]`` (DESIGN.md's order) and
the input ``u`` is the total force on the end-effector, N (gravity not
pre-compensated). An optional force ``f_s`` (N, world frame) acts on the sphere.

    M(q) q̈ + C(q, q̇) = [u_x, u_y, u_z, 0, 0] + J_B(q)ᵀ f_s

with ``M = ∂²T/∂q̇²``, ``C = (∂/∂q ∂T/∂q̇) q̇ − ∂(T − V)/∂q`` and ``J_B = ∂r_B/∂q``.

The seed document prints M and C with typos (M's (4,4) entry, C's first two rows and the sign of
the x_AB y_AB ẋ_AB ẏ_AB term in C's third row and in its equation (7)); this derivation is the
truth. docs/physics.md lists them; tests/model/test_seed_equations.py shows each one.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from model.geometry import NU as N_INPUTS
from model.geometry import NX as N_STATES
from model.geometry import sway_angle
from model.linear import zoh
from model.params import Configuration, PlantParams

#: Largest horizontal offset, as a fraction of l, that the coordinates accept:
#: at x_AB² + y_AB² = l² the pole is horizontal and z_AB's derivative is singular.
DOMAIN_MARGIN = 1.0 - 1e-9


class DomainError(ValueError):
    """A state outside the coordinates' domain (pole at or beyond horizontal)."""


def q_qdot(x):
    """Split a state (10,) into generalised coordinates and velocities (5,), (5,)."""
    q = ca.vertcat(x[0], x[1], x[2], x[6], x[7])
    qd = ca.vertcat(x[3], x[4], x[5], x[8], x[9])
    return q, qd


def state_of(q, qd):
    """The state (10,) of generalised coordinates and velocities (5,), (5,): the
    inverse of :func:`q_qdot`; ``state_of(q̇, q̈)`` is ẋ."""
    return ca.vertcat(q[:3], qd[:3], q[3:], qd[3:])


@dataclass(frozen=True)
class CasadiFunctions:
    """The CasADi Functions of one configuration; ``p = [m_e, m_s, l, g]``.

    Attributes:
        mass_matrix: (q[5], p[4]) -> M (5, 5).
        bias: (q[5], qdot[5], p[4]) -> C (5,).
        sphere_jacobian: (q[5], p[4]) -> J_B = ∂r_B/∂q (3, 5).
        sphere_position: (q[5], p[4]) -> r_B (3,), m.
        dynamics: (x[10], u[3], f_s[3], p[4]) -> ẋ (10,).
        energy: (x[10], p[4]) -> T + V, J.
        jacobians: (x[10], u[3], f_s[3], p[4]) -> (∂ẋ/∂x (10,10), ∂ẋ/∂u (10,3), ∂ẋ/∂f_s (10,3)).
    """

    mass_matrix: ca.Function
    bias: ca.Function
    sphere_jacobian: ca.Function
    sphere_position: ca.Function
    dynamics: ca.Function
    energy: ca.Function
    jacobians: ca.Function


@cache
def casadi_functions(configuration: Configuration) -> CasadiFunctions:
    """Derive the plant's equations of motion symbolically, once per configuration."""
    if configuration not in ("inverted", "hanging"):
        raise ValueError(f"configuration must be 'inverted' or 'hanging' (got {configuration!r})")
    sign = 1.0 if configuration == "inverted" else -1.0
    q = ca.SX.sym("q", 5)
    qd = ca.SX.sym("qd", 5)
    p = ca.SX.sym("p", 4)
    m_e, m_s, length, g = p[0], p[1], p[2], p[3]
    z_ab = sign * ca.sqrt(length**2 - q[3] ** 2 - q[4] ** 2)
    r_b = ca.vertcat(q[0] + q[3], q[1] + q[4], q[2] + z_ab)
    v_b = ca.jtimes(r_b, q, qd)
    kinetic = 0.5 * m_e * ca.sumsqr(qd[:3]) + 0.5 * m_s * ca.sumsqr(v_b)
    potential = m_e * g * q[2] + m_s * g * r_b[2]
    mass = ca.hessian(kinetic, qd)[0]
    momentum = ca.gradient(kinetic, qd)
    bias = ca.jtimes(momentum, q, qd) - ca.gradient(kinetic - potential, q)
    j_b = ca.jacobian(r_b, q)

    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", N_INPUTS)
    f_s = ca.SX.sym("f_s", 3)
    qx, qdx = q_qdot(x)
    subs = {"from": [q, qd], "to": [qx, qdx]}
    mass_x = ca.substitute([mass], subs["from"], subs["to"])[0]
    bias_x = ca.substitute([bias], subs["from"], subs["to"])[0]
    j_b_x = ca.substitute([j_b], subs["from"], subs["to"])[0]
    generalised_force = ca.vertcat(u, 0, 0) + j_b_x.T @ f_s
    qdd = ca.solve(mass_x, generalised_force - bias_x)
    xdot = state_of(qdx, qdd)
    energy = ca.substitute([kinetic + potential], subs["from"], subs["to"])[0]

    return CasadiFunctions(
        mass_matrix=ca.Function("mass_matrix", [q, p], [mass], ["q", "p"], ["M"]),
        bias=ca.Function("bias", [q, qd, p], [bias], ["q", "qdot", "p"], ["C"]),
        sphere_jacobian=ca.Function("sphere_jacobian", [q, p], [j_b], ["q", "p"], ["J_B"]),
        sphere_position=ca.Function("sphere_position", [q, p], [r_b], ["q", "p"], ["r_B"]),
        **state_space_functions(x, u, f_s, p, xdot, energy),
    )


def state_space_functions(x, u, f_s, p, xdot, energy) -> dict[str, ca.Function]:
    """The Functions every derived plant has, from its symbols and expressions:
    ``dynamics`` (x, u, f_s, p) -> ẋ, ``energy`` (x, p) -> E and ``jacobians``
    (x, u, f_s, p) -> (∂ẋ/∂x, ∂ẋ/∂u, ∂ẋ/∂f_s)."""
    return {
        "dynamics": ca.Function(
            "dynamics", [x, u, f_s, p], [xdot], ["x", "u", "f_s", "p"], ["xdot"]
        ),
        "energy": ca.Function("energy", [x, p], [energy], ["x", "p"], ["E"]),
        "jacobians": ca.Function(
            "jacobians",
            [x, u, f_s, p],
            [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(xdot, f_s)],
            ["x", "u", "f_s", "p"],
            ["A", "B", "B_s"],
        ),
    }


def checked_vector(v, n: int, name: str) -> np.ndarray:
    """``v`` as a float array (n,); ValueError naming ``name`` if it has another size or a
    non-finite entry."""
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (n,):
        raise ValueError(f"{name} must have {n} entries (got {v.shape[0]})")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} has a non-finite entry: {v.tolist()}")
    return v


class Plant:
    """Numpy front end to the derived equations of one parameter set.

    All methods take and return numpy arrays in SI units and raise
    :class:`DomainError` for a state whose pole is at or beyond horizontal, or
    ``ValueError`` for a non-finite input.
    """

    def __init__(self, params: PlantParams):
        self.params = params
        self.functions = casadi_functions(params.configuration)
        self._p = np.array(params.as_vector())

    # -- checks -----------------------------------------------------------------
    def check_offset(self, x_ab: float, y_ab: float) -> None:
        """Raise DomainError unless x_AB² + y_AB² < l² (with a tiny margin)."""
        r2 = x_ab * x_ab + y_ab * y_ab
        if not r2 < (DOMAIN_MARGIN * self.params.l) ** 2:
            raise DomainError(
                f"sphere offset sqrt(x_AB²+y_AB²) = {np.sqrt(r2):.6g} m is not below the pole "
                f"length l = {self.params.l} m: the pole is horizontal or beyond, where the "
                "coordinates are singular"
            )

    def _state(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (N_STATES,):
            raise ValueError(f"state must have {N_STATES} entries (got {x.shape[0]})")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"state has a non-finite entry: {x.tolist()}")
        self.check_offset(x[6], x[7])
        return x

    # -- the equations ----------------------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        """M(q), (5, 5), kg, for q = [x_A, y_A, z_A, x_AB, y_AB] (5,)."""
        q = checked_vector(q, 5, "q")
        self.check_offset(q[3], q[4])
        return np.array(self.functions.mass_matrix(q, self._p))

    def bias(self, q, qdot) -> np.ndarray:
        """C(q, q̇), (5,), N: Coriolis, centrifugal and gravity terms."""
        q = checked_vector(q, 5, "q")
        qdot = checked_vector(qdot, 5, "qdot")
        self.check_offset(q[3], q[4])
        return np.array(self.functions.bias(q, qdot, self._p)).reshape(-1)

    def dynamics(self, x, u, f_sphere=None) -> np.ndarray:
        """ẋ (10,) for state x (10,), end-effector force u (3,) N, sphere force (3,) N."""
        x = self._state(x)
        u = checked_vector(u, N_INPUTS, "u")
        f_s = np.zeros(3) if f_sphere is None else checked_vector(f_sphere, 3, "f_sphere")
        return np.array(self.functions.dynamics(x, u, f_s, self._p)).reshape(-1)

    def energy(self, x) -> float:
        """Kinetic plus potential energy, J (potential zero at z = 0)."""
        return float(self.functions.energy(self._state(x), self._p))

    def sphere_position(self, x) -> np.ndarray:
        """Position of the sphere's centre B, (3,), m."""
        x = self._state(x)
        q = np.array([x[0], x[1], x[2], x[6], x[7]])
        return np.array(self.functions.sphere_position(q, self._p)).reshape(-1)

    def sway_angle(self, x) -> float:
        """The pole's angle from the vertical, rad: asin(sqrt(x_AB² + y_AB²) / l)."""
        return float(sway_angle(self._state(x), self.params.l))

    # -- linear models ----------------------------------------------------------
    def equilibrium(self) -> tuple[np.ndarray, np.ndarray]:
        """(x_op, u_op): at rest at the origin, pole vertical, u = (0, 0, (m_e+m_s) g)."""
        return np.zeros(N_STATES), np.array([0.0, 0.0, self.params.total_mass * self.params.g])

    def linearize(self, x_op=None, u_op=None, f_sphere=None):
        """Continuous Jacobians (A (10,10), B (10,3)) of ``dynamics`` at an operating point.

        Defaults to :meth:`equilibrium`.
        """
        A, B, _ = self._jacobians(x_op, u_op, f_sphere)
        return A, B

    def sphere_force_matrix(self, x_op=None, u_op=None, f_sphere=None) -> np.ndarray:
        """∂ẋ/∂f_s (10, 3) at the operating point: how a force on the sphere enters."""
        return self._jacobians(x_op, u_op, f_sphere)[2]

    def _jacobians(self, x_op, u_op, f_sphere):
        x_eq, u_eq = self.equilibrium()
        x = x_eq if x_op is None else self._state(x_op)
        u = u_eq if u_op is None else checked_vector(u_op, N_INPUTS, "u_op")
        f_s = np.zeros(3) if f_sphere is None else checked_vector(f_sphere, 3, "f_sphere")
        return tuple(np.array(m) for m in self.functions.jacobians(x, u, f_s, self._p))

    def discretize(self, dt: float, x_op=None, u_op=None) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold discretisation (Ad (10,10), Bd (10,3)) of :meth:`linearize`."""
        A, B = self.linearize(x_op, u_op)
        return zoh(A, B, dt)
