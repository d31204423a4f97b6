"""The seed document's printed equations (1)–(12), typed in literally, against the derivation.

The seed (``seed/pole_on_end_effector.md``, the inverted case) writes the sphere's height above
the pivot as ``sqrt(l² − x_AB² − y_AB²)`` in (1)–(4) and as ``z_AB`` in (7)–(12). Here every
printed formula takes ``z`` = z_AB, which is ``+sqrt(l² − x_AB² − y_AB²)`` for the inverted pole
(then (1)–(4) are exactly as printed) and ``−sqrt(…)`` for the hanging load: the printed formulas
hold for both once written in z_AB. Where the seed has a typo the function takes ``corrected``
and the line is marked ``TYPO``; docs/physics.md lists them. Each typo has a test showing that the
printed form disagrees with the derivation and the corrected form agrees.

Arrays: one row per random state; ``q``, ``qd``, ``qdd`` (n, 5) ordered
[x_A, y_A, z_A, x_AB, y_AB]; ``u`` (n, 3) N; ``p`` (n, 4) = [m_e, m_s, l, g].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import model

N_SAMPLES = 1000
TOL = 1e-9  # relative agreement demanded of a correct formula
Q_IN_X = [0, 1, 2, 6, 7]  # where q sits in the state vector
QD_IN_X = [3, 4, 5, 8, 9]


# -- the seed's equations, as printed --------------------------------------------------------
def eq1_sphere_position(q, z):
    """(1): r_B, (n, 3) m."""
    x_a, y_a, z_a, x, y = q.T
    return np.stack([x_a + x, y_a + y, z_a + z], axis=1)


def eq2_sphere_velocity(q, qd, z):
    """(2): v_B, (n, 3) m/s."""
    x, y = q[:, 3], q[:, 4]
    xd_a, yd_a, zd_a, xd, yd = qd.T
    return np.stack([xd_a + xd, yd_a + yd, zd_a - (x * xd + y * yd) / z], axis=1)


def eq3_kinetic(q, qd, z, p):
    """(3): T, (n,) J."""
    m_e, m_s, l, _ = p.T  # noqa: E741 — the seed's name
    x, y = q[:, 3], q[:, 4]
    xd_a, yd_a, zd_a, xd, yd = qd.T
    return 0.5 * m_e * (xd_a**2 + yd_a**2 + zd_a**2) + 0.5 * m_s * (
        xd_a**2
        + yd_a**2
        + zd_a**2
        + xd**2
        + yd**2
        + (x**2 * xd**2 + y**2 * yd**2 + 2 * x * y * xd * yd) / (l**2 - x**2 - y**2)
        + 2 * xd_a * xd
        + 2 * yd_a * yd
        - 2 * zd_a * (x * xd + y * yd) / z
    )


def eq4_potential(q, z, p):
    """(4): V, (n,) J."""
    m_e, m_s, _, g = p.T
    z_a = q[:, 2]
    return m_e * g * z_a + m_s * g * (z_a + z)


def eqs5_to_9_residual(q, qd, qdd, z, u, p, *, corrected):
    """(5)–(9): left-hand side minus right-hand side, (n, 5) N."""
    m_e, m_s, l, g = p.T  # noqa: E741 — the seed's name
    x, y = q[:, 3], q[:, 4]
    xd, yd = qd[:, 3], qd[:, 4]
    xdd_a, ydd_a, zdd_a, xdd, ydd = qdd.T
    cross = 2 if corrected else -2  # TYPO (7): printed "− 2 x_AB y_AB ẋ_AB ẏ_AB / z_AB³"
    e5 = (m_e + m_s) * xdd_a + m_s * xdd - u[:, 0]
    e6 = (m_e + m_s) * ydd_a + m_s * ydd - u[:, 1]
    e7 = (
        (m_e + m_s) * (zdd_a + g)
        - m_s
        * (
            xd**2 * (l**2 - y**2) / z**3
            + x / z * xdd
            + yd**2 * (l**2 - x**2) / z**3
            + y / z * ydd
            + cross * x * y * xd * yd / z**3
        )
        - u[:, 2]
    )
    e8 = (
        m_s * (xdd_a + xdd)
        - m_s * x * (g + zdd_a) / z
        + m_s * (x**2 * xdd + x * xd**2 + x * y * ydd + x * yd**2) / z**2
        + m_s * (x**3 * xd**2 + 2 * x**2 * y * xd * yd + x * y**2 * yd**2) / z**4
    )
    e9 = (
        m_s * (ydd_a + ydd)
        - m_s * y * (g + zdd_a) / z
        + m_s * (y**2 * ydd + y * yd**2 + y * x * xdd + y * xd**2) / z**2
        + m_s * (y**3 * yd**2 + 2 * y**2 * x * yd * xd + y * x**2 * xd**2) / z**4
    )
    return np.stack([e5, e6, e7, e8, e9], axis=1)


def eq11_mass_matrix(q, z, p, *, corrected):
    """(11): M, (n, 5, 5) kg."""
    m_e, m_s = p[:, 0], p[:, 1]
    x, y = q[:, 3], q[:, 4]
    o = np.zeros_like(x)
    m = m_e + m_s
    m44 = m_s + m_s * (x**2 if corrected else x) / z**2  # TYPO (11) (4,4): printed x_AB/z_AB²
    rows = [
        [m, o, o, m_s, o],
        [o, m, o, o, m_s],
        [o, o, m, -m_s * x / z, -m_s * y / z],
        [m_s, o, -m_s * x / z, m44, m_s * x * y / z**2],
        [o, m_s, -m_s * y / z, m_s * x * y / z**2, m_s + m_s * y**2 / z**2],
    ]
    return np.moveaxis(np.array(rows), -1, 0)


def eq12_row1_printed(z, p):
    """(12) row 1 as printed: five entries where the vector C has one, (n, 5)."""
    m_s = p[:, 1]
    o = np.zeros_like(z)
    return np.stack([o, m_s, -m_s * z / z, m_s * z / z**2, m_s + m_s * z / z**2], axis=1)


def eq12_row2_printed(z):
    """(12) row 2 as printed: ``0 & 0 & 0``, three entries where C has one, (n, 3)."""
    return np.zeros((len(z), 3))


def eq12_bias(q, qd, z, p, *, corrected):
    """(12): C, (n, 5) N, with rows 1 and 2 read as the scalar 0 (see the two functions above)."""
    m_e, m_s, l, g = p.T  # noqa: E741 — the seed's name
    x, y = q[:, 3], q[:, 4]
    xd, yd = qd[:, 3], qd[:, 4]
    o = np.zeros_like(x)
    cross = 2 if corrected else -2  # TYPO (12) row 3: printed "− 2 x_AB y_AB ẋ_AB ẏ_AB / z_AB³"
    c3 = (m_e + m_s) * g - m_s * (
        xd**2 * (l**2 - y**2) / z**3 + yd**2 * (l**2 - x**2) / z**3 + cross * x * y * xd * yd / z**3
    )
    c4 = -m_s * g * x / z + m_s * x * ((xd**2 + yd**2) / z**2 + (x * xd + y * yd) ** 2 / z**4)
    c5 = -m_s * g * y / z + m_s * y * ((xd**2 + yd**2) / z**2 + (x * xd + y * yd) ** 2 / z**4)
    return np.stack([o, o, c3, c4, c5], axis=1)


def cross_term_typo_size(q, qd, z, p):
    """What the sign typo in (7) and (12) row 3 adds: 4 m_s x_AB y_AB ẋ_AB ẏ_AB / z_AB³, N."""
    return 4 * p[:, 1] * q[:, 3] * q[:, 4] * qd[:, 3] * qd[:, 4] / z**3


# -- random states and the derivation's values at them ---------------------------------------
@dataclass(frozen=True)
class Sample:
    """Random states of one configuration with the model's values there."""

    configuration: str
    q: np.ndarray
    qd: np.ndarray
    u: np.ndarray
    p: np.ndarray
    z: np.ndarray  # z_AB, (n,) m
    M: np.ndarray  # (n, 5, 5)
    C: np.ndarray  # (n, 5)
    qdd: np.ndarray  # from model dynamics, (n, 5)
    r_b: np.ndarray  # (n, 3)
    j_b: np.ndarray  # (n, 3, 5)
    energy: np.ndarray  # T + V, (n,)
    energy_at_rest: np.ndarray  # T + V with q̇ = 0, i.e. V, (n,)


def _stack_maps(out, rows, n):
    """A mapped CasADi output (rows, cols·n) as (n, rows, cols)."""
    a = np.array(out)
    return a.reshape(rows, n, -1).transpose(1, 0, 2)


def draw_sample(configuration, seed, n=N_SAMPLES) -> Sample:
    """n random states, parameters and forces, offsets up to 0.9 l, evaluated with the model."""
    rng = np.random.default_rng(seed)
    p = np.column_stack(
        [
            rng.uniform(0.5, 20.0, n),  # m_e
            rng.uniform(0.05, 5.0, n),  # m_s
            rng.uniform(0.2, 3.0, n),  # l
            rng.uniform(1.0, 25.0, n),  # g
        ]
    )
    l = p[:, 2]  # noqa: E741
    radius = 0.9 * l * np.sqrt(rng.uniform(0.0, 1.0, n))
    angle = rng.uniform(0.0, 2 * np.pi, n)
    q = np.column_stack([rng.normal(size=(n, 3)), radius * np.cos(angle), radius * np.sin(angle)])
    qd = np.column_stack([rng.normal(size=(n, 3)), l[:, None] * rng.normal(size=(n, 2))])
    u = rng.normal(size=(n, 3)) * (p[:, 0] + p[:, 1])[:, None] * p[:, 3:4]
    sign = 1.0 if configuration == "inverted" else -1.0
    z = sign * np.sqrt(l**2 - q[:, 3] ** 2 - q[:, 4] ** 2)

    f = model.casadi_functions(configuration)
    x = np.zeros((n, model.N_STATES))
    x[:, Q_IN_X], x[:, QD_IN_X] = q, qd
    x_rest = x.copy()
    x_rest[:, QD_IN_X] = 0.0
    xdot = np.array(f.dynamics.map(n)(x.T, u.T, np.zeros((3, n)), p.T)).T
    energy = f.energy.map(n)
    return Sample(
        configuration=configuration,
        q=q,
        qd=qd,
        u=u,
        p=p,
        z=z,
        M=_stack_maps(f.mass_matrix.map(n)(q.T, p.T), 5, n),
        C=np.array(f.bias.map(n)(q.T, qd.T, p.T)).T,
        qdd=xdot[:, QD_IN_X],
        r_b=np.array(f.sphere_position.map(n)(q.T, p.T)).T,
        j_b=_stack_maps(f.sphere_jacobian.map(n)(q.T, p.T), 3, n),
        energy=np.array(energy(x.T, p.T)).reshape(-1),
        energy_at_rest=np.array(energy(x_rest.T, p.T)).reshape(-1),
    )


@pytest.fixture(scope="module", params=["inverted", "hanging"])
def s(request) -> Sample:
    return draw_sample(request.param, seed=7 if request.param == "inverted" else 8)


def rel_err(printed, derived):
    """Entry-wise |printed − derived|, relative to the largest |derived| entry of that state."""
    axes = tuple(range(1, np.ndim(derived)))
    scale = np.max(np.abs(derived), axis=axes, keepdims=True) if axes else np.abs(derived)
    return np.abs(printed - derived) / scale


def residual_scale(s: Sample):
    """Per state and equation (n, 5): |u_i| + Σ_j |M_ij q̈_j| + |C_i|, the size of the terms."""
    u5 = np.column_stack([s.u, np.zeros((len(s.u), 2))])
    return np.abs(u5) + np.einsum("nij,nj->ni", np.abs(s.M), np.abs(s.qdd)) + np.abs(s.C)


# -- (1)–(4): kinematics and energies --------------------------------------------------------
def test_eq1_sphere_position(s):
    assert rel_err(eq1_sphere_position(s.q, s.z), s.r_b).max() < TOL


def test_eq2_sphere_velocity(s):
    v_b = np.einsum("nij,nj->ni", s.j_b, s.qd)
    assert rel_err(eq2_sphere_velocity(s.q, s.qd, s.z), v_b).max() < TOL


def test_hanging_sphere_sits_below_the_pivot(s):
    """The sign convention: z_AB = +sqrt(…) inverted, −sqrt(…) hanging, in the derivation too."""
    height = s.r_b[:, 2] - s.q[:, 2]
    assert np.all(height > 0) if s.configuration == "inverted" else np.all(height < 0)


def test_eq3_kinetic_energy(s):
    kinetic = eq3_kinetic(s.q, s.qd, s.z, s.p)
    quadratic_form = 0.5 * np.einsum("ni,nij,nj->n", s.qd, s.M, s.qd)
    assert rel_err(kinetic, quadratic_form).max() < TOL
    assert np.max(np.abs(kinetic - (s.energy - s.energy_at_rest)) / np.abs(kinetic)) < TOL


def test_eq4_potential_energy(s):
    potential = eq4_potential(s.q, s.z, s.p)
    scale = s.p[:, 3] * (s.p[:, 0] + s.p[:, 1]) * (np.abs(s.q[:, 2]) + s.p[:, 2])
    assert np.max(np.abs(potential - s.energy_at_rest) / scale) < TOL


# -- (11): the mass matrix -------------------------------------------------------------------
def test_eq11_corrected_mass_matrix_matches_derivation(s):
    assert rel_err(eq11_mass_matrix(s.q, s.z, s.p, corrected=True), s.M).max() < TOL


def test_eq11_printed_mass_matrix_is_wrong_exactly_at_4_4(s):
    err = rel_err(eq11_mass_matrix(s.q, s.z, s.p, corrected=False), s.M)
    wrong = np.argwhere(err.max(axis=0) > TOL)
    assert wrong.tolist() == [[3, 3]]
    assert np.mean(err[:, 3, 3] > 1e-3) > 0.9


# -- (12): the bias vector -------------------------------------------------------------------
def test_eq12_row1_is_a_copied_matrix_row_where_zero_belongs(s):
    printed = eq12_row1_printed(s.z, s.p)
    assert printed.shape == (N_SAMPLES, 5)  # a matrix row, not the scalar entry of a vector
    assert np.all(np.abs(printed).max(axis=1) >= s.p[:, 1])  # it holds m_s, and more
    assert np.all(np.abs(s.C[:, 0]) <= TOL * np.abs(s.C).max(axis=1))  # the derivation: 0


def test_eq12_row2_has_three_entries_but_reads_as_the_right_zero(s):
    printed = eq12_row2_printed(s.z)
    assert printed.shape == (N_SAMPLES, 3)
    assert np.all(printed == 0)
    assert np.all(np.abs(s.C[:, 1]) <= TOL * np.abs(s.C).max(axis=1))


def test_eq12_row3_has_the_cross_term_sign_flipped(s):
    printed = eq12_bias(s.q, s.qd, s.z, s.p, corrected=False)[:, 2]
    typo = cross_term_typo_size(s.q, s.qd, s.z, s.p)
    assert np.mean(rel_err(printed, s.C[:, 2]) > 1e-3) > 0.5
    assert rel_err(printed - typo, s.C[:, 2]).max() < TOL  # exactly that term, nothing else


def test_eq12_corrected_bias_matches_derivation(s):
    assert rel_err(eq12_bias(s.q, s.qd, s.z, s.p, corrected=True), s.C).max() < TOL


def test_eq12_printed_bias_rows_4_and_5_are_right(s):
    err = rel_err(eq12_bias(s.q, s.qd, s.z, s.p, corrected=False), s.C)
    assert np.argwhere(err.max(axis=0) > TOL).ravel().tolist() == [2]


# -- (5)–(9): the Lagrange equations, with q̈ from the model's dynamics -------------------------
def test_eqs5_to_9_corrected_hold_along_model_dynamics(s):
    res = eqs5_to_9_residual(s.q, s.qd, s.qdd, s.z, s.u, s.p, corrected=True)
    assert np.max(np.abs(res) / residual_scale(s)) < TOL


def test_eqs5_to_9_printed_fail_only_in_eq7_by_the_cross_term(s):
    res = eqs5_to_9_residual(s.q, s.qd, s.qdd, s.z, s.u, s.p, corrected=False)
    rel = np.abs(res) / residual_scale(s)
    assert np.argwhere(rel.max(axis=0) > TOL).ravel().tolist() == [2]
    assert np.mean(rel[:, 2] > 1e-4) > 0.5
    typo = cross_term_typo_size(s.q, s.qd, s.z, s.p)
    assert np.max(np.abs(res[:, 2] - typo) / residual_scale(s)[:, 2]) < TOL


# -- a consequence of (8): the sway that rides along a constant acceleration -----------------
@pytest.mark.parametrize("configuration", ["inverted", "hanging"])
def test_steady_sway_under_constant_horizontal_acceleration(configuration):
    """Offset x_AB = z_AB·a/(g + z̈_A) with the pole at rest relative to A is an equilibrium of
    the relative motion while u = (m_e+m_s)·(a, 0, g) accelerates the whole at a."""
    params = model.PlantParams(configuration=configuration)
    plant = model.Plant(params)
    a = 3.0  # m/s²
    tan = a / params.g  # x_AB / z_AB
    x_ab = params.sign * params.l * tan / np.sqrt(1 + tan**2)
    state = np.zeros(model.N_STATES)
    state[3], state[6] = 1.5, x_ab  # any common velocity
    xdot = plant.dynamics(state, params.total_mass * np.array([a, 0.0, params.g]))
    np.testing.assert_allclose(xdot[3:6], [a, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(xdot[8:10], [0.0, 0.0], atol=1e-12)
    assert np.sign(x_ab) == (1 if configuration == "inverted" else -1)  # leans into / trails a
