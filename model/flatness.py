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
with bounded snap needs a bounded force. The derivatives come from CasADi (jtimes),
from the same few lines that state the geometry.

The path is given in end-effector-at-rest coordinates, ``c = r_B − s·l·ẑ``: at rest
the path's point is the end-effector's position, so targets mean the same in both
plans. Only the length l enters the kinematics; the masses only enter the force.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from model.geometry import payload_point
from model.params import Configuration, PlantParams


def payload_coordinates() -> np.ndarray:
    """T (10, 10): the linearised change of coordinates from the state to
    ``[c (3), ċ (3), x_AB, y_AB, ẋ_AB, ẏ_AB]``, the payload path's point and velocity
    (c = r_A + (x_AB, y_AB, 0) to first order) with the sway kept as it is."""
    T = np.eye(10)
    T[0, 6] = T[1, 7] = 1.0  # c_x = x_A + x_AB, c_y = y_A + y_AB
    T[3, 8] = T[4, 9] = 1.0  # their rates
    return T


@cache
def flat_map(configuration: Configuration) -> ca.Function:
    """(c, v, a, j, snap (3 each), p = [m_e, m_s, l, g]) -> (x (10,), u (3,)), CasADi."""
    sign = 1.0 if configuration == "inverted" else -1.0
    c, v, a, j, snap = (ca.SX.sym(name, 3) for name in ("c", "v", "a", "j", "snap"))
    p = ca.SX.sym("p", 4)
    m_e, m_s, length, g = p[0], p[1], p[2], p[3]
    up = ca.DM([0.0, 0.0, 1.0])
    w = a + g * up
    n = w / ca.norm_2(w)
    n_dot = ca.jtimes(n, a, j)
    n_ddot = ca.jtimes(n_dot, a, j) + ca.jtimes(n_dot, j, snap)
    offset = sign * length * n  # r_B − r_A
    r_a = c + sign * length * up - offset
    v_a = v - sign * length * n_dot
    a_a = a - sign * length * n_ddot
    x = ca.vertcat(r_a, v_a, offset[:2], sign * length * n_dot[:2])
    u = m_e * (a_a + g * up) + m_s * w
    return ca.Function(
        "flat_map", [c, v, a, j, snap, p], [x, u], ["c", "v", "a", "j", "snap", "p"], ["x", "u"]
    )


#: Samples per call of the mapped flat map (evaluated in chunks, padded).
CHUNK = 64


@cache
def _flat_chunk(configuration: Configuration) -> ca.Function:
    return flat_map(configuration).map(CHUNK)


def flat_states(params: PlantParams, c, v, a, j, snap) -> tuple[np.ndarray, np.ndarray]:
    """States (n, 10) and forces (n, 3) N along a payload path sampled n times.

    Args:
        params: the plant (l, masses, g, configuration).
        c, v, a, j, snap: the path (end-effector-at-rest coordinates) and its first
            four derivatives, each (n, 3), SI units.
    """
    path = np.hstack([np.atleast_2d(d) for d in (c, v, a, j, snap)])  # (n, 15)
    n = path.shape[0]
    chunks = -(-n // CHUNK)
    padded = np.zeros((chunks * CHUNK, 15))
    padded[:n] = path
    f = _flat_chunk(params.configuration)
    p = np.array(params.as_vector())
    xs, us = [], []
    for i in range(chunks):
        block = padded[i * CHUNK : (i + 1) * CHUNK].T
        x, u = f(block[0:3], block[3:6], block[6:9], block[9:12], block[12:15], p)
        xs.append(np.array(x))
        us.append(np.array(u))
    return np.hstack(xs)[:, :n].T, np.hstack(us)[:, :n].T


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
    (m_e+m_s)·c̈_h − s·m_e·(l/g)·c⁗_h (the force balance of flat_map, linearised).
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
