"""The plants' acceleration-input form: the actuated coordinates' accelerations given, the
unactuated ones and the actuated forces that go with them, from the same Lagrangian.

Every kind of plant (model/kinds.py) has generalised coordinates ``q = [q_a, q_u]``: three
actuated ``q_a`` (the end-effector's x_A, y_A, z_A, or the crane's trolley x_T, y_T and rope
length L: the state's ``POS``) and two unactuated ``q_u = [x_AB, y_AB]``, and

    M(q) q̈ + C(q, q̇) = [u; 0] + J_B(q)ᵀ f_s.

Partitioned, with the generalised force ``g = J_Bᵀ f_s − C`` split alike:

    M_aa q̈_a + M_au q̈_u = u + g_a
    M_ua q̈_a + M_uu q̈_u =     g_u

so given ``q̈_a = a``, the lower block gives ``q̈_u = M_uu⁻¹ (g_u − M_ua a)`` (M_uu, the
load's own inertia about the pivot, is positive definite inside the domain) and the upper
one the force ``u = M_aa a + M_au q̈_u − g_a`` that achieves it. This is how a drive in speed
mode moves its axes (sim/speed_drive.py): it prescribes the accelerations and applies the
force they take. Fed back to the force dynamics, that force gives the same accelerations
(tests/model/test_acceleration_input.py).
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from model.geometry import NU, NX
from model.kinds import PlantKind, derived, load_jacobian
from model.plant import q_qdot, state_of


@cache
def acceleration_input(kind: PlantKind) -> ca.Function:
    """(x (10,), a (3,) m/s², f_s (3,) N, p (4,)) -> (ẋ (10,), u (3,) N) for a plant of
    ``kind``: the state's rate with the actuated coordinates accelerating at ``a`` (the
    end-effector's, or the trolley's and the rope's L̈), and the input force that does it."""
    functions = derived(kind)
    x = ca.SX.sym("x", NX)
    a = ca.SX.sym("a", NU)
    f_s = ca.SX.sym("f_s", 3)
    p = ca.SX.sym("p", 4)
    q, qd = q_qdot(x)
    mass = functions.mass_matrix(q, p)
    force = load_jacobian(kind)(q, p).T @ f_s - functions.bias(q, qd, p)
    act, un = slice(0, NU), slice(NU, 5)
    qdd_u = ca.solve(mass[un, un], force[un] - mass[un, act] @ a)
    u = mass[act, act] @ a + mass[act, un] @ qdd_u - force[act]
    xdot = state_of(qd, ca.vertcat(a, qdd_u))
    names = ["x", "a", "f_s", "p"], ["xdot", "u"]
    return ca.Function(f"acceleration_input_{kind}", [x, a, f_s, p], [xdot, u], *names)
