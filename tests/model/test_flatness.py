"""The flat map against the derived dynamics: a payload path's state and force satisfy
the Lagrangian's equations of motion (an independent check: the map never sees M or C)."""

from __future__ import annotations

import numpy as np
import pytest

from model import POS, SWAY, VEL, Plant, PlantParams
from model.flatness import flat_states

PLANTS = [
    PlantParams(),
    PlantParams(m_e=10.0, m_s=5.0, l=1.0, configuration="hanging"),
    PlantParams(m_e=1.3, m_s=0.7, l=0.8, configuration="hanging"),
]


def _path(t: np.ndarray):
    """A smooth 3D path and its four derivatives (sines: every derivative exact)."""
    amp = np.array([0.3, -0.2, 0.1])
    w = np.array([2.1, 1.7, 2.9])
    ph = np.array([0.1, 0.5, 1.0])
    arg = np.outer(t, w) + ph
    derivs = []
    for k in range(5):
        derivs.append(amp * w**k * np.sin(arg + k * np.pi / 2))
    return derivs


@pytest.mark.parametrize("params", PLANTS, ids=lambda p: f"{p.configuration}-{p.l}")
def test_the_flat_state_and_force_satisfy_the_equations_of_motion(params):
    t = np.linspace(0.0, 3.0, 61)
    h = 1e-4
    x, u = flat_states(params, *_path(t))
    x_h, _ = flat_states(params, *_path(t + h))
    x_m, _ = flat_states(params, *_path(t - h))
    xdot_numeric = (x_h - x_m) / (2 * h)
    plant = Plant(params)
    for k in range(t.size):
        xdot = plant.dynamics(x[k], u[k])
        np.testing.assert_allclose(xdot, xdot_numeric[k], atol=2e-6)
    # the state's rates are the path's own: velocity entries are position derivatives
    np.testing.assert_allclose(x[:, VEL], xdot_numeric[:, POS], atol=1e-6)


@pytest.mark.parametrize("params", PLANTS, ids=lambda p: f"{p.configuration}-{p.l}")
def test_at_rest_the_path_point_is_the_end_effector_and_the_force_holds_the_weight(params):
    c = np.array([[0.2, -0.1, 0.3]])
    z = np.zeros((1, 3))
    x, u = flat_states(params, c, z, z, z, z)
    np.testing.assert_allclose(x[0, POS], c[0], atol=1e-15)
    np.testing.assert_allclose(x[0, VEL.start :], 0.0, atol=1e-15)
    np.testing.assert_allclose(u[0], [0.0, 0.0, params.total_mass * params.g], rtol=1e-15)


def test_a_steady_acceleration_leans_the_pole_by_atan_a_over_g():
    for params in PLANTS:
        a = np.array([[1.5, 0.0, 0.0]])
        z = np.zeros((1, 3))
        x, u = flat_states(params, z, z, a, z, z)
        lean = np.arcsin(x[0, SWAY][0] / params.l)
        assert lean == pytest.approx(params.sign * np.arctan(1.5 / params.g), rel=1e-12)
        assert u[0, 0] == pytest.approx(params.total_mass * 1.5, rel=1e-12)


@pytest.mark.parametrize("params", PLANTS, ids=lambda p: f"{p.configuration}-{p.l}")
def test_the_flat_output_of_a_flat_state_is_the_path_again(params):
    from model.flatness import flat_output

    t = np.linspace(0.0, 2.0, 21)
    c, v, a, j, s = _path(t)
    for d in (c, v, a, j, s):
        d[:, 2] = 0.0  # flat_output takes the vertical motion as given
    x, u = flat_states(params, c, v, a, j, s)
    for k in range(t.size):
        out = flat_output(params, x[k], u[k])
        np.testing.assert_allclose(out[:4], [c[k], v[k], a[k], j[k]], atol=1e-12)
        # the snap from the force is first order in the sway: a few % here
        np.testing.assert_allclose(out[4], s[k], atol=0.05 * np.abs(s).max())
