"""The hoisting crane (model/hoist.py) against an independent Newton–Euler derivation, its
energy, the fixed-rope plant it reduces to, the rope's tension and its linearisation.

Arrays: one row per random state; ``x`` (n, 10) in the layout
[x_T, y_T, L, ẋ_T, ẏ_T, L̇, x_AB, y_AB, ẋ_AB, ẏ_AB]; ``u`` (n, 3) = [F_x, F_y, F_w] N;
``f_s`` (n, 3) N; ``p`` (n, 4) = [m_t, m_w, m_s, g].

The winch's sign: F_w is the generalised force on L, so it does work F_w L̇, and the rope's
tension turns the drum in the paying-out sense (a hanging load unwinds a free drum):
``m_w L̈ = F_w + T_rope``. The other sign, ``m_w L̈ = F_w − T_rope``, is what one writes if
one thinks of the tension as "pulling the rope in"; it is wrong: the constraint force of
|r_B − r_T| = L must do no net virtual work, and with ê·(δr_B − δr_T) = δL the load's share
(−T ê·δr_B) and the trolley's (+T ê·δr_T) add up to −T δL, which only the drum's +T δL
cancels. The Lagrangian agrees with ``+``; holding a hanging load at rest takes
F_w = −m_s g (the winch pulls in).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import model
from model import NU, NX, SWAY, SWAY_RATE, VEL
from model.hoist import HoistParams, HoistPlant, hoist_functions, load_position
from tests.model.derivatives import central_difference
from tests.model.rk4 import rk4_step

N_SAMPLES = 1000
TOL = 1e-9  # relative agreement demanded of two derivations of the same physics


# -- the independent derivation ----------------------------------------------------------------
def newton_euler(x, u, f_s, p):
    """Accelerations q̈ (n, 5) and rope tension (n,) N from Newton's law for each body.

    Unknowns per state: [ẍ_T, ÿ_T, L̈, ẍ_AB, ÿ_AB, T_rope]. With h = sqrt(L² − x_AB² − y_AB²)
    the load sits at r_B = r_T + (x_AB, y_AB, −h) and the rope's unit vector from the
    trolley to the load is ê = (x_AB, y_AB, −h)/L. Differentiating h² = L² − x_AB² − y_AB²
    twice: ḣ = (L L̇ − x_AB ẋ_AB − y_AB ẏ_AB)/h and

        z̈_AB = −ḧ = −(L L̈ − x_AB ẍ_AB − y_AB ÿ_AB)/h − (L̇² − ẋ_AB² − ẏ_AB² − ḣ²)/h.

    The six equations:
        load      m_s r̈_B = m_s (0, 0, −g) + f_s − T ê                 (3)
        trolley   m_t (ẍ_T, ÿ_T) = (F_x, F_y) + T (ê_x, ê_y)            (2; rails take z)
        winch     m_w L̈ = F_w + T                                       (1; see the module)
    """
    n = len(x)
    m_t, m_w, m_s, g = p.T
    length, ld, ox, oy, oxd, oyd = x[:, 2], x[:, 5], x[:, 6], x[:, 7], x[:, 8], x[:, 9]
    h = np.sqrt(length**2 - ox**2 - oy**2)
    hd = (length * ld - ox * oxd - oy * oyd) / h
    z_known = -(ld**2 - oxd**2 - oyd**2 - hd**2) / h  # z̈_AB's velocity part
    e = np.column_stack([ox, oy, -h]) / length[:, None]

    a = np.zeros((n, 6, 6))
    b = np.zeros((n, 6))
    # load, x and y: m_s (ẍ_T + ẍ_AB) + T ê = f_s
    for k in (0, 1):
        a[:, k, k] = a[:, k, 3 + k] = m_s
        a[:, k, 5] = e[:, k]
        b[:, k] = f_s[:, k]
    # load, z: m_s z̈_AB + T ê_z = −m_s g + f_z
    a[:, 2, 2] = -m_s * length / h
    a[:, 2, 3] = m_s * ox / h
    a[:, 2, 4] = m_s * oy / h
    a[:, 2, 5] = e[:, 2]
    b[:, 2] = -m_s * g + f_s[:, 2] - m_s * z_known
    # trolley: m_t ẍ_T − T ê_x = F_x
    for k in (0, 1):
        a[:, 3 + k, k] = m_t
        a[:, 3 + k, 5] = -e[:, k]
        b[:, 3 + k] = u[:, k]
    # winch: m_w L̈ − T = F_w
    a[:, 5, 2] = m_w
    a[:, 5, 5] = -1.0
    b[:, 5] = u[:, 2]
    solution = np.linalg.solve(a, b[..., None])[..., 0]
    return solution[:, :5], solution[:, 5]


def hand_load_position(x):
    """r_B (n, 3) m by hand: the trolley at height 0, the load h below it."""
    h = np.sqrt(x[:, 2] ** 2 - x[:, 6] ** 2 - x[:, 7] ** 2)
    return np.column_stack([x[:, 0] + x[:, 6], x[:, 1] + x[:, 7], -h])


# -- random states -----------------------------------------------------------------------------
def random_sample(seed, n=N_SAMPLES):
    """n random (x, u, f_s, p): L in [0.5, 3] m, offsets up to 0.8 L, every velocity and force
    non-zero, masses over two decades."""
    rng = np.random.default_rng(seed)
    p = np.column_stack(
        [
            rng.uniform(0.5, 50.0, n),  # m_t
            rng.uniform(0.05, 10.0, n),  # m_w
            rng.uniform(0.05, 10.0, n),  # m_s
            rng.uniform(1.0, 25.0, n),  # g
        ]
    )
    m_t, _, m_s, g = p.T
    length = rng.uniform(0.5, 3.0, n)
    radius = 0.8 * length * np.sqrt(rng.uniform(0.0, 1.0, n))
    angle = rng.uniform(0.0, 2 * np.pi, n)
    x = rng.normal(size=(n, NX))
    x[:, 2] = length
    x[:, SWAY] = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
    x[:, SWAY_RATE] *= length[:, None]
    weight = ((m_t + m_s) * g)[:, None]
    u = rng.normal(size=(n, NU)) * weight
    f_s = rng.normal(size=(n, 3)) * (m_s * g)[:, None]
    return x, u, f_s, p


def model_values(x, u, f_s, p):
    """The CasADi model's q̈ (n, 5) and tension (n,) at the sample."""
    f = hoist_functions()
    n = len(x)
    xdot = np.array(f.dynamics.map(n)(x.T, u.T, f_s.T, p.T)).T
    tension = np.array(f.tension.map(n)(x.T, u.T, f_s.T, p.T)).reshape(-1)
    return xdot[:, [3, 4, 5, 8, 9]], tension


# -- 1. the Lagrangian against Newton–Euler ----------------------------------------------------
@pytest.mark.parametrize("with_load_force", [False, True])
def test_lagrangian_equals_newton_euler(with_load_force):
    x, u, f_s, p = random_sample(seed=11 + with_load_force)
    f_s = f_s if with_load_force else 0 * f_s
    qdd, tension = model_values(x, u, f_s, p)
    qdd_ne, tension_ne = newton_euler(x, u, f_s, p)

    scale = np.abs(qdd_ne).max(axis=1, keepdims=True)
    assert np.max(np.abs(qdd - qdd_ne) / scale) < TOL
    # the size of the terms whose projection on ê is the tension
    m_s, g = p[:, 2], p[:, 3]
    r_b_dd = qdd_ne[:, [0, 1]] + qdd_ne[:, [3, 4]]
    tension_scale = m_s * (g + np.linalg.norm(r_b_dd, axis=1)) + np.linalg.norm(f_s, axis=1)
    assert np.max(np.abs(tension - tension_ne) / tension_scale) < TOL
    assert np.mean(tension_ne < 0) > 0.1  # slack ropes are in the sample, with both signs


def test_load_position_and_jacobian_are_the_hanging_kinematics():
    x, *_ = random_sample(seed=13, n=200)
    f = hoist_functions()
    q = x[:, [0, 1, 2, 6, 7]]
    r_b = np.array(f.load_position.map(len(q))(q.T)).T
    np.testing.assert_allclose(r_b, hand_load_position(x), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(load_position(x), r_b, rtol=1e-14, atol=1e-14)  # numpy's
    assert np.all(r_b[:, 2] < 0)  # below the trolley
    # |r_B − r_T| = L: the rope's length is the coordinate L
    np.testing.assert_allclose(
        np.linalg.norm(r_b - np.column_stack([q[:, :2], 0 * q[:, 0]]), axis=1), q[:, 2]
    )
    # J_B = ∂r_B/∂q: the identity in x and y, and ∂z_AB/∂(L, x_AB, y_AB) = (−L, x_AB, y_AB)/h
    j_b = np.array(f.load_jacobian.map(len(q))(q.T)).reshape(3, len(q), 5).transpose(1, 0, 2)
    h = -r_b[:, 2]
    expected = np.zeros_like(j_b)
    expected[:, 0, [0, 3]] = expected[:, 1, [1, 4]] = 1.0
    expected[:, 2, 2:] = np.column_stack([-q[:, 2], q[:, 3], q[:, 4]]) / h[:, None]
    np.testing.assert_allclose(j_b, expected, rtol=1e-14, atol=1e-14)


# -- 2. energy and work ------------------------------------------------------------------------
PARAMS = HoistParams(m_t=10.0, m_w=4.0, m_s=1.0, g=9.81)
# Sway in both axes, the rope hauled in at 1 m/s (it coasts to 1.24 m, then pays out).
X0 = np.array([0.1, -0.2, 1.5, 0.3, -0.2, -1.0, 0.3, -0.2, 0.4, 0.3])
DURATION = 3.0  # s
STEP = 1e-3  # s, RK4


def simulate(u, x0=X0, params=PARAMS, duration=DURATION, h=STEP) -> np.ndarray:
    """RK4 trajectory under constant u (3,) N, f_s = 0, (n + 1, 10) including x0."""
    f = hoist_functions()
    p = params.as_vector()
    x = ca.SX.sym("x", NX)
    step = ca.Function("step", [x], [rk4_step(lambda y: f.dynamics(y, u, [0, 0, 0], p), x, h)])
    steps = np.array(step.mapaccum(round(duration / h))(x0)).T
    return np.vstack([x0, steps])


def energies(trajectory, params=PARAMS) -> np.ndarray:
    """T + V along a trajectory (n, 10), (n,) J."""
    energy = hoist_functions().energy.map(len(trajectory))
    return np.array(energy(trajectory.T, params.as_vector())).reshape(-1)


def test_free_motion_conserves_energy():
    """u = 0: the free drum lets the load pay the rope out; T + V is constant to RK4 accuracy."""
    traj = simulate([0.0, 0.0, 0.0])
    energy = energies(traj)
    assert np.ptp(traj[:, 2]) > 3.0  # the rope really ran (about m_s g/(m_w+m_s) t²/2)
    assert np.ptp(np.linalg.norm(traj[:, SWAY], axis=1)) > 0.1  # and the load swung
    assert np.max(np.abs(energy - energy[0])) / np.max(np.abs(energy)) < 1e-8


@pytest.mark.parametrize("trolley_forces", [(0.0, 0.0), (3.0, -2.0)])
def test_constant_forces_change_the_energy_by_their_work(trolley_forces):
    """Constant u: T + V − F_x x_T − F_y y_T − F_w L is constant, since dE/dt = u·(ẋ_T, ẏ_T, L̇).

    The winch holds 80 % of the load's weight (F_w = −0.8 m_s g) and the rope starts paying
    out at 0.3 m/s, so it runs out by almost 3 m: F_w ΔL is over half the energy's size, and
    the check fails if F_w were not the generalised force on L (or had the other sign)."""
    u = np.array([*trolley_forces, -0.8 * PARAMS.m_s * PARAMS.g])
    x0 = X0.copy()
    x0[5] = 0.3  # L̇
    traj = simulate(u, x0)
    energy = energies(traj)
    work = traj[:, :3] @ u
    scale = np.max(np.abs(energy))
    assert abs(u[2] * (traj[-1, 2] - traj[0, 2])) > 0.5 * scale
    assert np.max(np.abs(energy - work - (energy[0] - work[0]))) / scale < 1e-8


# -- 3. the fixed rope -------------------------------------------------------------------------
def affine_root(value_at, index):
    """The scalar input s with value_at(s)[index] = 0, for value_at affine in s (per state)."""
    v0, v1 = value_at(0.0)[:, index], value_at(1.0)[:, index]
    return -v0 / (v1 - v0)


def test_a_held_rope_is_the_fixed_pole_hanging_plant():
    """With L̇ = 0 and the winch force F_w* that makes L̈ = 0, the rope is, for that instant, a
    rod of length L: the hoist's trolley (ẍ_T, ÿ_T) and sway (ẍ_AB, ÿ_AB) accelerations are the
    fixed plant's (model.plant, hanging, l = L, m_e = m_t) at the same horizontal state.

    The fixed plant's end-effector also moves in z, with its own weight m_e g in V: the
    matching state has z_A = ż_A = 0 and the u_z* that gives z̈_A = 0, i.e. the force the
    hoist's rails exert (the trolley's weight plus the rope's downward pull T h/L). Then both
    are a trolley of mass m_t on a horizontal plane carrying a load on a rod of length L, with
    the same (F_x, F_y) and f_s. F_w* must be −T_rope (the winch holds the load by pulling in),
    and u_z* = m_t g + T_rope h/L checks the tension against the fixed plant's reaction.
    """
    x, u, f_s, p = random_sample(seed=17, n=300)
    x[:, 5] = 0.0
    n = len(x)
    m_t, _, m_s, g = p.T
    hoist = hoist_functions()

    def hoist_qdd(f_w):
        u_h = np.column_stack([u[:, :2], np.broadcast_to(f_w, n)])
        return np.array(hoist.dynamics.map(n)(x.T, u_h.T, f_s.T, p.T)).T

    f_w = affine_root(hoist_qdd, 5)
    u_held = np.column_stack([u[:, :2], f_w])
    xdot_h = hoist_qdd(f_w)
    tension = np.array(hoist.tension.map(n)(x.T, u_held.T, f_s.T, p.T)).reshape(-1)

    fixed = model.casadi_functions("hanging")
    p_f = np.column_stack([m_t, m_s, x[:, 2], g])
    x_f = x.copy()
    x_f[:, 2] = x_f[:, 5] = 0.0  # z_A, ż_A

    def fixed_xdot(u_z):
        u_f = np.column_stack([u[:, :2], np.broadcast_to(u_z, n)])
        return np.array(fixed.dynamics.map(n)(x_f.T, u_f.T, f_s.T, p_f.T)).T

    u_z = affine_root(fixed_xdot, 5)
    xdot_f = fixed_xdot(u_z)

    scale = np.abs(xdot_h[:, [3, 4, 8, 9]]).max(axis=1)
    assert np.max(np.abs(xdot_h[:, 5]) / scale) < TOL  # L̈ = 0
    assert np.max(np.abs(xdot_f[:, 5]) / scale) < TOL  # z̈_A = 0
    for k in (3, 4, 8, 9):  # ẍ_T, ÿ_T; ẍ_AB, ÿ_AB
        assert np.max(np.abs(xdot_h[:, k] - xdot_f[:, k]) / scale) < TOL
    force_scale = np.abs(tension) + m_t * g + np.abs(u).max(axis=1)
    assert np.max(np.abs(f_w + tension) / force_scale) < TOL
    h = -hand_load_position(x)[:, 2]
    assert np.max(np.abs(u_z - (m_t * g + tension * h / x[:, 2])) / force_scale) < TOL


# -- 4. tension --------------------------------------------------------------------------------
HOIST = HoistPlant(PARAMS)


def at_rest(length=1.2):
    x = np.zeros(NX)
    x[2] = length
    return x


def test_hanging_still_the_tension_is_the_weight_and_the_winch_pulls_in():
    m_s, g = PARAMS.m_s, PARAMS.g
    u = [0.0, 0.0, -m_s * g]
    assert PARAMS.winch_hold == u[2]
    np.testing.assert_allclose(HOIST.dynamics(at_rest(), u), np.zeros(NX), atol=1e-14)
    assert HOIST.tension(at_rest(), u) == pytest.approx(m_s * g, rel=1e-14)


def test_a_free_drum_pays_out_under_the_load():
    """F_w = 0: the load and the drum accelerate together (an Atwood machine),
    L̈ = m_s g/(m_w + m_s) > 0 with T = m_w m_s g/(m_w + m_s)."""
    m_w, m_s, g = PARAMS.m_w, PARAMS.m_s, PARAMS.g
    xdot = HOIST.dynamics(at_rest(), [0.0, 0.0, 0.0])
    assert xdot[5] == pytest.approx(m_s * g / (m_w + m_s), rel=1e-14)
    assert HOIST.tension(at_rest(), [0.0, 0.0, 0.0]) == pytest.approx(
        m_w * m_s * g / (m_w + m_s), rel=1e-14
    )


@pytest.mark.parametrize("speed", [0.5, 2.0, -3.0])
def test_swinging_through_the_bottom_the_tension_adds_the_centripetal_force(speed):
    """The load passing under the trolley at speed v (trolley at rest, the winch holding):
    T = m_s (g + v²/L)."""
    m_s, g = PARAMS.m_s, PARAMS.g
    x = at_rest(length=1.2)
    x[8], x[9] = 0.6 * speed, 0.8 * speed
    expected = m_s * (g + speed**2 / 1.2)
    u = [0.0, 0.0, -expected]
    assert HOIST.dynamics(x, u)[5] == pytest.approx(0.0, abs=1e-14)  # the rope holds its length
    assert HOIST.tension(x, u) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("trolley_force", [0.0, 400.0])
def test_paying_out_faster_than_free_fall_slackens_the_rope(trolley_force):
    """At rest, T = m_s (m_w g − F_w)/(m_w + m_s): a winch paying out harder than m_w g would
    drive the drum alone faster than the load can fall, so the rope would have to push
    (T < 0). The trolley's hard acceleration (40 g here) is perpendicular to the straight
    rope and leaves the tension alone."""
    m_w, m_s, g = PARAMS.m_w, PARAMS.m_s, PARAMS.g
    u = [trolley_force, 0.0, 3.0 * m_w * g]
    expected = m_s * (m_w * g - u[2]) / (m_w + m_s)
    assert expected < 0
    assert HOIST.tension(at_rest(), u) == pytest.approx(expected, rel=1e-14)
    assert HOIST.dynamics(at_rest(), u)[5] > g  # the rope pays out faster than free fall


# -- 5. linearisation --------------------------------------------------------------------------
def test_jacobians_equal_finite_differences():
    x = X0
    u = np.array([15.0, -8.0, -5.0])
    A, B = HOIST.linearize(x, u)
    A_fd = central_difference(lambda v: HOIST.dynamics(v, u), x)
    B_fd = central_difference(lambda v: HOIST.dynamics(x, v), u)
    assert np.abs(A[SWAY_RATE, 2]).max() > 0.1  # the rope length reaches the sway
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6 * np.abs(B).max())


@pytest.mark.parametrize("seed", range(4))
def test_small_sway_frequency_at_rest(seed):
    """At rest with the winch holding (F_w = −m_s g): six rigid-body zeros (x_T, y_T, L) and
    ±i sqrt(g/L (1 + m_s/m_t)) twice (x and y), the trolley–pendulum's coupled frequency."""
    rng = np.random.default_rng(seed)
    params = HoistParams(
        m_t=rng.uniform(0.5, 50),
        m_w=rng.uniform(0.05, 10),
        m_s=rng.uniform(0.05, 10),
        g=rng.uniform(1, 25),
    )
    length = rng.uniform(0.5, 3.0)
    A, _ = HoistPlant(params).linearize(at_rest(length), [0.0, 0.0, -params.m_s * params.g])
    omega = np.sqrt(params.g / length * (1 + params.m_s / params.m_t))
    eig = np.linalg.eigvals(A)
    tol = 1e-6 * omega
    zero = np.abs(eig) < tol
    assert zero.sum() == 6
    assert np.abs(eig[~zero].real).max() < tol
    assert np.sort(eig[~zero].imag) == pytest.approx([-omega, -omega, omega, omega], abs=tol)


def test_a_light_load_sways_with_the_pendulum_period():
    length = 2.0
    params = HoistParams(m_t=1e3, m_s=1e-4)
    A, _ = HoistPlant(params).linearize(at_rest(length), [0.0, 0.0, -params.m_s * params.g])
    omega = np.abs(np.linalg.eigvals(A).imag).max()
    assert 2 * np.pi / omega == pytest.approx(2 * np.pi * np.sqrt(length / params.g), rel=1e-6)


# -- 6. bad input ------------------------------------------------------------------------------
def state(length, x_ab, y_ab):
    x = at_rest(length)
    x[VEL] = 0.2, 0.0, 0.1
    x[SWAY] = x_ab, y_ab
    x[SWAY_RATE] = -0.1, 0.0
    return x


CALLS = {
    "dynamics": lambda x: HOIST.dynamics(x, [0, 0, -10]),
    "tension": lambda x: HOIST.tension(x, [0, 0, -10]),
    "energy": lambda x: HOIST.energy(x),
    "linearize": lambda x: HOIST.linearize(x, [0, 0, -10]),
}
L = 1.2


@pytest.mark.parametrize("call", CALLS, ids=str)
@pytest.mark.parametrize("length", [0.0, -0.5])
def test_a_rope_length_not_positive_is_a_domain_error(call, length):
    with pytest.raises(model.DomainError, match=r"rope length L = .* is not positive"):
        CALLS[call](state(length, 0.0, 0.0))


@pytest.mark.parametrize("call", CALLS, ids=str)
@pytest.mark.parametrize(
    "offset", [(L, 0.0), (0.0, -L), (1.5 * L, 0.2), (L / np.sqrt(2), L / np.sqrt(2))], ids=str
)
def test_a_horizontal_rope_is_a_domain_error(call, offset):
    with pytest.raises(model.DomainError, match=r"sqrt\(x_AB²\+y_AB²\) = .* rope length L = 1\.2"):
        CALLS[call](state(L, *offset))


@pytest.mark.parametrize("call", CALLS, ids=str)
def test_just_inside_the_domain_the_results_are_finite(call):
    result = CALLS[call](state(L, 0.999 * L, 0.0))
    for part in result if isinstance(result, tuple) else (result,):
        assert np.all(np.isfinite(part))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_is_a_value_error(bad):
    x = state(L, 0.1, 0.0)
    x[3] = bad
    with pytest.raises(ValueError, match="x has a non-finite entry"):
        HOIST.dynamics(x, [0, 0, 0])
    with pytest.raises(ValueError, match="u has a non-finite entry"):
        HOIST.dynamics(state(L, 0.1, 0.0), [0, bad, 0])
    with pytest.raises(ValueError, match="f_s must have 3 entries"):
        HOIST.tension(state(L, 0.1, 0.0), [0, 0, 0], [1.0, 2.0])


@pytest.mark.parametrize("field", ["m_t", "m_w", "m_s", "g", "length_min", "length_max"])
@pytest.mark.parametrize("value", [0.0, -1.0, np.nan, np.inf, "1"])
def test_bad_params_are_a_settings_error_naming_the_field(field, value):
    with pytest.raises(model.SettingsError) as caught:
        HoistParams(**{field: value})
    assert caught.value.field == field


def test_a_length_range_upside_down_is_a_settings_error():
    with pytest.raises(model.SettingsError) as caught:
        HoistParams(length_min=2.0, length_max=1.0)
    assert caught.value.field == "length_max"
    assert HoistParams().as_vector() == [10.0, 1.0, 1.0, 9.81]
