"""The acceleration-input form (model/acceleration_input.py) against the force dynamics: the
force it reports, fed to model/plant.py's and model/hoist.py's dynamics, gives back the
prescribed and the solved accelerations, at random states of every kind of plant."""

from __future__ import annotations

import numpy as np
import pytest

from model import NU, NX, POS, SWAY, SWAY_RATE, VEL
from model.acceleration_input import acceleration_input
from model.hoist import LENGTH
from model.kinds import KINDS, derived

N = 500
TOL = 1e-10


def random_sample(kind: str, seed: int):
    """n random (x, a, f_s, p): masses over two decades, lengths 0.3–3 m, the pole or rope up
    to 70° off vertical, every velocity non-zero, accelerations up to 20 m/s²."""
    rng = np.random.default_rng(seed)
    carrier, g = rng.uniform(0.1, 20.0, N), rng.uniform(1.0, 25.0, N)
    mass, length = rng.uniform(0.05, 10.0, (N, 2)), rng.uniform(0.3, 3.0, N)
    x = rng.normal(size=(N, NX))
    if kind == "hoist":  # p = [m_t, m_w, m_s, g], the length a state
        p = np.column_stack([carrier, mass, g])
        x[:, LENGTH] = length
    else:  # p = [m_e, m_s, l, g]
        p = np.column_stack([carrier, mass[:, 0], length, g])
    angle = rng.uniform(0, np.radians(70), N)
    direction = rng.uniform(0, 2 * np.pi, N)
    x[:, SWAY] = (length * np.sin(angle))[:, None] * np.column_stack(
        [np.cos(direction), np.sin(direction)]
    )
    x[:, SWAY_RATE] *= length[:, None]
    a = rng.uniform(-20, 20, (N, NU))
    f_s = rng.normal(size=(N, 3)) * 5.0
    return x, a, f_s, p


@pytest.mark.parametrize("kind", KINDS)
def test_the_force_it_reports_gives_back_its_accelerations(kind):
    x, a, f_s, p = random_sample(kind, seed=KINDS.index(kind))
    xdot, u = acceleration_input(kind).map(N)(x.T, a.T, f_s.T, p.T)
    xdot, u = np.array(xdot).T, np.array(u).T
    np.testing.assert_array_equal(xdot[:, VEL], a)  # prescribed
    np.testing.assert_array_equal(xdot[:, POS], x[:, VEL])
    np.testing.assert_array_equal(xdot[:, SWAY], x[:, SWAY_RATE])
    forward = np.array(derived(kind).dynamics.map(N)(x.T, u.T, f_s.T, p.T)).T
    scale = np.abs(forward).max(axis=1, keepdims=True)
    assert np.max(np.abs(forward - xdot) / scale) < TOL
    assert np.abs(xdot[:, SWAY_RATE]).max() > 1.0  # the load really reacts


@pytest.mark.parametrize("kind", KINDS)
def test_the_force_is_affine_in_the_acceleration_with_the_mass_matrixs_schur_complement(kind):
    """u(a) − u(0) = (M_aa − M_au M_uu⁻¹ M_ua) a: the effective inertia the drive feels."""
    x, a, f_s, p = random_sample(kind, seed=10 + KINDS.index(kind))
    f = acceleration_input(kind).map(N)
    u_a = np.array(f(x.T, a.T, f_s.T, p.T)[1]).T
    u_0 = np.array(f(x.T, 0 * a.T, f_s.T, p.T)[1]).T
    q = x[:, [0, 1, 2, 6, 7]]
    mass = np.array(derived(kind).mass_matrix.map(N)(q.T, p.T)).reshape(5, N, 5).transpose(1, 0, 2)
    schur = mass[:, :3, :3] - mass[:, :3, 3:] @ np.linalg.solve(mass[:, 3:, 3:], mass[:, 3:, :3])
    expected = np.einsum("nij,nj->ni", schur, a)
    np.testing.assert_allclose(u_a - u_0, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
