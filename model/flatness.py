"""The pendulum's flat output: the payload's path gives the whole state and the force.

The pole is massless and hinged at both ends, so the only force it puts on the
sphere acts along it: ``m_s (r̈_B + g ẑ) = F_rod``, parallel to ``r_B − r_A``. With
``w = r̈_B + g ẑ`` and ``n = w / |w|`` (nonlinear, exact; no small-angle step):

    r_B − r_A = s·l·n                      (s = +1 inverted: the pole pushes;
                                             s = −1 hanging: the rope pulls)
    u = m_e (r̈_A + g ẑ) + m_s (r̈_B + g ẑ)  (the end-effector's force balance)

So the sphere's position and its derivatives up to the 4th (snap) fix the state
``[r_A, ṙ_A, x_AB, y_AB, ẋ_AB, ẏ_AB]`` and the force ``u``: the sphere's position is
the flat output (Fliess et al. 1995). ṅ needs the jerk and n̈ the snap, so a path
with bounded snap needs a bounded force. With ``r = |w|``, ``ṙ = n·j`` and
``r̈ = ṅ·j + n·snap``, the quotient rule gives ``ṅ = (j − n ṙ)/r`` and
``n̈ = (snap − 2 ṅ ṙ − n r̈)/r``: closed form and vectorised over a whole move's
samples, which a step-free replan at 1 kHz needs (tens of µs for a thousand samples;
CasADi's per-call conversions cost 60 µs for one).

The path is given in end-effector-at-rest coordinates, ``c = r_B − s·l·ẑ``: at rest
the path's point is the end-effector's position, so targets mean the same in both
plans. Only the length l enters the kinematics; the masses only enter the force.
"""

from __future__ import annotations

import numpy as np

from model.geometry import POS, SWAY, SWAY_RATE, VEL, payload_point
from model.params import PlantParams


def payload_coordinates() -> np.ndarray:
    """T (10, 10): the linearised change of coordinates from the state to
    ``[c (3), ċ (3), x_AB, y_AB, ẋ_AB, ẏ_AB]``, the payload path's point and velocity
    (c = r_A + (x_AB, y_AB, 0) to first order) with the sway kept as it is."""
    T = np.eye(10)
    T[0, 6] = T[1, 7] = 1.0  # c_x = x_A + x_AB, c_y = y_A + y_AB
    T[3, 8] = T[4, 9] = 1.0  # their rates
    return T


def flat_states(params: PlantParams, c, v, a, j, snap) -> tuple[np.ndarray, np.ndarray]:
    """States (n, 10) and forces (n, 3) N along a payload path sampled n times.

    Closed form, vectorised over the samples (the direction's derivatives by the
    quotient rule, see the module docstring); checked against the Lagrangian's
    equations of motion in tests/model/test_flatness.py.

    Args:
        params: the plant (l, masses, g, configuration).
        c, v, a, j, snap: the path (end-effector-at-rest coordinates) and its first
            four derivatives, each (n, 3), SI units.
    """
    c, v, a, j, snap = (np.atleast_2d(np.asarray(d, dtype=float)) for d in (c, v, a, j, snap))
    sl, g = params.sign * params.l, params.g
    _, n, n_dot, n_ddot = direction(a, j, snap, g)
    x = np.empty((c.shape[0], 10))
    x[:, POS] = c - sl * n
    x[:, 2] += sl
    x[:, VEL] = v - sl * n_dot
    x[:, SWAY] = sl * n[:, :2]
    x[:, SWAY_RATE] = sl * n_dot[:, :2]
    u = params.m_e * (a - sl * n_ddot) + params.m_s * a
    u[:, 2] += params.total_mass * g
    return x, u


def direction(a, j, snap, g: float) -> tuple[np.ndarray, ...]:
    """|w| (n, 1) and the unit vector n = w/|w| with its first two time derivatives, each
    (n, 3), of ``w = a + g ẑ`` along n path samples' acceleration, jerk and snap (each
    (n, 3), SI units; g in m/s²): the direction a massless pole or rope takes (the
    quotient rule, see the module docstring)."""
    w = np.array(a, dtype=float)
    w[:, 2] += g
    r = np.sqrt(np.einsum("ij,ij->i", w, w))[:, None]  # |w|
    n = w / r
    r_dot = np.einsum("ij,ij->i", n, j)[:, None]
    n_dot = (j - n * r_dot) / r
    r_ddot = np.einsum("ij,ij->i", n_dot, j)[:, None] + np.einsum("ij,ij->i", n, snap)[:, None]
    n_ddot = (snap - 2.0 * n_dot * r_dot - n * r_ddot) / r
    return r, n, n_dot, n_ddot


def path_point(params: PlantParams, x) -> tuple[np.ndarray, np.ndarray]:
    """The payload path's point (3,) m and velocity (3,) m/s of a state x (10,): where a
    plan starting from this state starts (model.geometry.payload_point)."""
    return payload_point(x, params.l, params.sign)


def flat_output(params: PlantParams, x, force, vertical=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The payload path's point and its first four derivatives (5, 3) for a state x (10,)
    under the force ``force`` (3,) N being applied.

    Position and velocity follow from the state. Acceleration and jerk follow from
    the pole's direction, since w = c̈ + g ẑ points along it (s·(x_AB, y_AB, z_AB)/l):
    c̈_h = (g + c̈_z)·s·(x_AB, y_AB)/h with h = √(l² − x_AB² − y_AB²). The state does
    not fix the vertical motion's acceleration, jerk and snap (that needs the force
    and its rate): they are ``vertical`` (m/s², m/s³, m/s⁴, e.g. the plan's). The
    horizontal snap follows from the force, to first order in the sway: u_h =
    (m_e+m_s)·c̈_h − s·m_e·(l/g)·c⁗_h (the force balance of flat_states, linearised).
    """
    x = np.asarray(x, dtype=float)
    sign, length, g = params.sign, params.l, params.g
    a_z, j_z, s_z = (float(value) for value in vertical)
    c, v = path_point(params, x)
    offset, rate = x[6:8], x[8:10]
    h = np.sqrt(max(length**2 - offset @ offset, 1e-12 * length**2))
    h_dot = -(offset @ rate) / h
    lean = sign * offset / h  # w_h / w_z
    lean_dot = sign * (rate / h - offset * h_dot / h**2)
    lift = g + a_z
    a = np.array([*(lift * lean), a_z])
    j = np.array([*(j_z * lean + lift * lean_dot), j_z])
    snap = np.zeros(3)
    snap[:2] = sign * g * (params.total_mass * a[:2] - np.asarray(force, dtype=float)[:2])
    snap[:2] /= params.m_e * length
    snap[2] = s_z
    return np.array([c, v, a, j, snap])
