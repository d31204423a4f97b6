"""Linear models: Jacobians against finite differences, the sway eigenvalues, exact ZOH."""

from __future__ import annotations

import numpy as np
import pytest

import model
from model import NU, NX, POS, SWAY, SWAY_RATE, VEL
from tests.model.derivatives import central_difference
from tests.model.rk4 import rk4_step

CONFIGURATIONS = ["inverted", "hanging"]
# Away from equilibrium: sway in both axes, every velocity non-zero, forces on both bodies.
X_OFF = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.2, 0.12, -0.07, 0.3, -0.25])
U_OFF = np.array([1.5, -2.0, 25.0])
F_OFF = np.array([0.3, -0.1, 0.2])


def operating_points(plant):
    """(name, x, u, f_s): the equilibrium and the point X_OFF, U_OFF, F_OFF."""
    x_eq, u_eq = plant.equilibrium()
    return [("equilibrium", x_eq, u_eq, np.zeros(3)), ("off", X_OFF, U_OFF, F_OFF)]


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
@pytest.mark.parametrize("seed", range(4))
def test_equilibrium_eigenvalues(configuration, seed):
    """Six rigid-body zeros and ±sqrt(g (m_e+m_s)/(m_e l)) twice (x and y): real inverted,
    imaginary hanging."""
    rng = np.random.default_rng(seed)
    params = model.PlantParams(
        m_e=rng.uniform(0.5, 20),
        m_s=rng.uniform(0.05, 5),
        l=rng.uniform(0.2, 3),
        g=rng.uniform(1, 25),
        configuration=configuration,
    )
    A, _ = model.Plant(params).linearize()
    omega = np.sqrt(params.g * (params.m_e + params.m_s) / (params.m_e * params.l))
    assert params.natural_frequency == pytest.approx(omega, rel=1e-15)
    eig = np.linalg.eigvals(A)
    tol = 1e-6 * omega
    zero = np.abs(eig) < tol
    assert zero.sum() == 6
    sway = eig[~zero]
    along, across = (
        (sway.real, sway.imag) if configuration == "inverted" else (sway.imag, sway.real)
    )
    assert np.abs(across).max() < tol
    assert np.sort(along) == pytest.approx([-omega, -omega, omega, omega], abs=tol)


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
def test_jacobians_equal_finite_differences(configuration):
    plant = model.Plant(model.PlantParams(configuration=configuration))
    for name, x, u, f_s in operating_points(plant):
        A, B = plant.linearize(x, u, f_s)
        A_fd = central_difference(lambda v, u=u, f_s=f_s: plant.dynamics(v, u, f_s), x)
        B_fd = central_difference(lambda v, x=x, f_s=f_s: plant.dynamics(x, v, f_s), u)
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6 * np.abs(A).max(), err_msg=name)
        np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6 * np.abs(B).max(), err_msg=name)


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
def test_sphere_force_matrix_equals_finite_differences(configuration):
    plant = model.Plant(model.PlantParams(configuration=configuration))
    for name, x, u, f_s in operating_points(plant):
        B_s = plant.sphere_force_matrix(x, u, f_s)
        B_s_fd = central_difference(lambda v, x=x, u=u: plant.dynamics(x, u, v), f_s)
        assert np.abs(B_s[model.SWAY_RATE]).max() > 0.1  # the sphere force reaches the sway
        np.testing.assert_allclose(
            B_s, B_s_fd, rtol=1e-6, atol=1e-6 * np.abs(B_s).max(), err_msg=name
        )


@pytest.mark.parametrize("configuration", CONFIGURATIONS)
@pytest.mark.parametrize("dt", [0.02, 0.5])
def test_discretize_equals_integrated_linear_flow(configuration, dt):
    """Ad, Bd against RK4 (1000 substeps) of ẋ = A x + B u from every basis vector of x and u:
    Φ' = A Φ, Φ(0) = I gives Ad; Γ' = A Γ + B, Γ(0) = 0 gives Bd."""
    plant = model.Plant(model.PlantParams(configuration=configuration))
    for name, x, u, _ in operating_points(plant):
        A, B = plant.linearize(x, u)
        Ad, Bd = plant.discretize(dt, x, u)
        h = dt / 1000
        phi, gamma = np.eye(model.N_STATES), np.zeros((model.N_STATES, model.N_INPUTS))
        for _ in range(1000):
            phi = rk4_step(lambda m, A=A: A @ m, phi, h)
            gamma = rk4_step(lambda m, A=A, B=B: A @ m + B, gamma, h)
        np.testing.assert_allclose(Ad, phi, rtol=0, atol=1e-10 * np.abs(phi).max(), err_msg=name)
        np.testing.assert_allclose(
            Bd, gamma, rtol=0, atol=1e-10 * np.abs(gamma).max(), err_msg=name
        )


def test_linearised_x_axis_is_the_textbook_cart_pole():
    """The per-axis equations of docs/physics.md: ẍ_AB = s g (m_e+m_s)/(m_e l) x_AB − u_x/m_e,
    ẍ_A = −s g m_s/(m_e l) x_AB + u_x/m_e, and z decoupled: z̈_A = u_z/(m_e+m_s) − g."""
    for configuration in CONFIGURATIONS:
        p = model.PlantParams(configuration=configuration)
        A, B = model.Plant(p).linearize()
        s = p.sign
        expected_A = np.zeros((NX, NX))
        expected_A[POS, VEL] = np.eye(3)
        expected_A[SWAY, SWAY_RATE] = np.eye(2)
        expected_B = np.zeros((NX, NU))
        for axis in (0, 1):  # x, then y
            accel, sway, sway_accel = (s_.start + axis for s_ in (VEL, SWAY, SWAY_RATE))
            expected_A[accel, sway] = -s * p.g * p.m_s / (p.m_e * p.l)  # ẍ_A
            expected_A[sway_accel, sway] = s * p.g * p.total_mass / (p.m_e * p.l)  # ẍ_AB
            expected_B[accel, axis] = 1 / p.m_e
            expected_B[sway_accel, axis] = -1 / p.m_e
        expected_B[VEL.start + 2, 2] = 1 / p.total_mass  # z̈_A
        np.testing.assert_allclose(A, expected_A, rtol=1e-12, atol=1e-12, err_msg=configuration)
        np.testing.assert_allclose(B, expected_B, rtol=1e-12, atol=1e-12, err_msg=configuration)
