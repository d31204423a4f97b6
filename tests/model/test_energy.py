"""Energy and work: the derived dynamics are consistent with the derived energy T + V.

Gravity is inside V, so with u = 0 (the whole plant falling freely) T + V is conserved; an
end-effector force u does work u·v_A and a sphere force f_s does work f_s·v_B.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import model
from tests.model.rk4 import rk4_step

DURATION = 5.0  # s
STEP = 1e-3  # s, RK4


def simulate(params: model.PlantParams, x0, u, duration=DURATION, h=STEP) -> np.ndarray:
    """RK4 trajectory of the plant under constant u (3,) N, (n + 1, 10) including x0.

    The step is built symbolically once and repeated in CasADi (``mapaccum``) for speed.
    """
    f = model.casadi_functions(params.configuration)
    p = params.as_vector()
    x = ca.SX.sym("x", model.N_STATES)
    step = ca.Function("step", [x], [rk4_step(lambda y: f.dynamics(y, u, [0, 0, 0], p), x, h)])
    n = round(duration / h)
    steps = np.array(step.mapaccum(n)(x0)).T
    return np.vstack([x0, steps])


def energies(params: model.PlantParams, trajectory) -> np.ndarray:
    """T + V along a trajectory (n, 10), (n,) J."""
    f = model.casadi_functions(params.configuration)
    n = len(trajectory)
    return np.array(f.energy.map(n)(trajectory.T, params.as_vector())).reshape(-1)


# A state with sway in both axes and every velocity non-zero, z_A = 1 m so that E(0) is not small.
X0 = np.array([0.1, -0.2, 1.0, 0.3, -0.2, 0.5, 0.08, -0.05, 0.02, -0.03])


@pytest.mark.parametrize("configuration", ["inverted", "hanging"])
def test_free_fall_conserves_energy(configuration):
    """u = 0: gravity accelerates both masses; T + V is constant to RK4 accuracy."""
    params = model.PlantParams(configuration=configuration)
    traj = simulate(params, X0, [0.0, 0.0, 0.0])
    energy = energies(params, traj)
    assert traj[-1, 2] < X0[2] - 100.0  # it really fell (about g t²/2 = 123 m)
    assert np.abs(energy[0]) > 10.0
    assert np.max(np.abs(energy - energy[0])) / np.abs(energy[0]) < 1e-8


@pytest.mark.parametrize(
    ("configuration", "u_z_over_weight"),
    # The pivot pushed up at its weight lets the hanging load swing; pushed down at its weight
    # (pivot accelerating down at about 2 g) the inverted pole swings the same way.
    [("hanging", 1.0), ("inverted", -1.0)],
)
def test_constant_force_energy_change_is_its_work(configuration, u_z_over_weight):
    """Constant u: T + V − u·r_A is constant, since dE/dt = u·v_A."""
    params = model.PlantParams(configuration=configuration)
    u = np.array([0.4, -0.3, u_z_over_weight * params.total_mass * params.g])
    traj = simulate(params, X0, u)
    invariant = energies(params, traj) - traj[:, model.POS] @ u
    sway = np.linalg.norm(traj[:, model.SWAY], axis=1)
    assert np.ptp(sway) > 0.05  # it swung
    scale = np.max(np.abs(energies(params, traj)))
    assert np.max(np.abs(invariant - invariant[0])) / scale < 1e-8


def random_states(rng, n, l):  # noqa: E741
    """n random states (n, 10) with offsets up to 0.9 l."""
    x = rng.normal(size=(n, model.N_STATES))
    radius = 0.9 * l * np.sqrt(rng.uniform(size=n))
    angle = rng.uniform(0, 2 * np.pi, n)
    x[:, model.SWAY] = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
    return x


@pytest.mark.parametrize("configuration", ["inverted", "hanging"])
def test_power_equals_work_rate_of_both_forces(configuration):
    """At random states, forces and parameters: d(T + V)/dt = u·v_A + f_s·v_B.

    v_B is computed here from the kinematics, v_B = v_A + (ẋ_AB, ẏ_AB, −(x_AB ẋ_AB +
    y_AB ẏ_AB)/z_AB); dE/dt is the exact directional derivative ∂E/∂x · ẋ.
    """
    f = model.casadi_functions(configuration)
    x, u, f_s, p = (ca.SX.sym(name, k) for name, k in [("x", 10), ("u", 3), ("f_s", 3), ("p", 4)])
    power = ca.jtimes(f.energy(x, p), x, f.dynamics(x, u, f_s, p))
    n = 1000
    power_map = ca.Function("power", [x, u, f_s, p], [power]).map(n)

    rng = np.random.default_rng(3)
    params = np.column_stack(
        [
            rng.uniform(0.5, 20, n),
            rng.uniform(0.05, 5, n),
            rng.uniform(0.2, 3, n),
            rng.uniform(1, 25, n),
        ]
    )
    m_e, m_s, l, g = params.T  # noqa: E741 — the seed's name
    states = random_states(rng, n, l)
    weight = ((m_e + m_s) * g)[:, None]
    forces, sphere_forces = rng.normal(size=(n, 3)) * weight, rng.normal(size=(n, 3)) * weight

    sign = 1.0 if configuration == "inverted" else -1.0
    (x_ab, y_ab), (xd_ab, yd_ab) = states[:, model.SWAY].T, states[:, model.SWAY_RATE].T
    z_ab = (model.sphere_position(states, l, sign) - states[:, model.POS])[:, 2]
    v_a = states[:, model.VEL]
    v_b = v_a + np.column_stack([xd_ab, yd_ab, -(x_ab * xd_ab + y_ab * yd_ab) / z_ab])

    for u_k, fs_k in [
        (forces, 0 * sphere_forces),
        (0 * forces, sphere_forces),
        (forces, sphere_forces),
    ]:
        got = np.array(power_map(states.T, u_k.T, fs_k.T, params.T)).reshape(-1)
        expected = np.sum(u_k * v_a, axis=1) + np.sum(fs_k * v_b, axis=1)
        # the size of the terms that cancel: the work rates and gravity's power
        scale = (
            np.linalg.norm(u_k, axis=1) * np.linalg.norm(v_a, axis=1)
            + np.linalg.norm(fs_k, axis=1) * np.linalg.norm(v_b, axis=1)
            + g * (m_e * np.abs(v_a[:, 2]) + m_s * np.abs(v_b[:, 2]))
        )
        assert np.max(np.abs(got - expected) / scale) < 1e-9
