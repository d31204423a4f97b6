"""The hoisting crane's flat map (model/hoist_flatness.py) against the crane's own model.

The expectations are independent of the map's formulas: a smooth analytic load path
(sines, every derivative exact), differentiated numerically along the map's states, must
satisfy the Lagrangian's equations of motion (model/hoist.py's CasADi derivation, which
the map never sees), give back the load where the model's kinematics put it, and have
the model's rope tension; at rest and under steady accelerations the results are the
textbook statics.

Arrays: ``x`` (n, 10) [x_T, y_T, L, ẋ_T, ẏ_T, L̇, x_AB, y_AB, ẋ_AB, ẏ_AB]; ``u`` (n, 3)
[F_x, F_y, F_w] N; the path's columns (n, 3) in m, m/s, ..., m/s⁴.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from model import POS, SWAY, SWAY_RATE, VEL
from model.hoist import HoistParams, HoistPlant, hoist_functions
from model.hoist_flatness import FlatMapError, hoist_flat_states

#: Central differences of the flat states over time: step, s. Their truncation error is
#: (h ω)²/6 ≈ 1e-8 relative at the paths' fastest ω = 3 rad/s; rounding adds
#: ε·|x|/h ≈ 1e-11.
STEP = 1e-4
#: The agreement demanded of a central difference, relative to the values' size.
FD_TOL = 1e-6


class SinePath:
    """c(t) = c0 + amp·sin(ω t + φ) per axis; its k-th derivative is exact.

    Args:
        c0, amp, omega, phase: (3,) each: m, m, rad/s, rad.
    """

    def __init__(self, c0, amp, omega, phase):
        self.c0, self.amp = np.asarray(c0, float), np.asarray(amp, float)
        self.omega, self.phase = np.asarray(omega, float), np.asarray(phase, float)

    def derivatives(self, t: np.ndarray) -> list[np.ndarray]:
        """[c, v, a, j, snap] at times t (n,), each (n, 3)."""
        arg = np.outer(t, self.omega) + self.phase
        out = [self.amp * self.omega**k * np.sin(arg + k * np.pi / 2) for k in range(5)]
        out[0] = out[0] + self.c0
        return out


def flat_along(params: HoistParams, path: SinePath, t: np.ndarray):
    """(x, u, tension) of the flat map along ``path`` at times t, and ẋ by central
    differences of x over t (n, 10)."""
    x, u, tension = hoist_flat_states(params, *path.derivatives(t))
    x_plus, _, _ = hoist_flat_states(params, *path.derivatives(t + STEP))
    x_minus, _, _ = hoist_flat_states(params, *path.derivatives(t - STEP))
    return x, u, tension, (x_plus - x_minus) / (2 * STEP)


def assert_close(actual, expected, tol=FD_TOL):
    """|actual − expected| ≤ tol·(1 + max|expected|), column by column."""
    actual, expected = np.atleast_2d(actual), np.atleast_2d(expected)
    scale = 1.0 + np.abs(expected).max(axis=0)
    assert np.all(np.abs(actual - expected) <= tol * scale), np.abs(actual - expected).max(axis=0)


@st.composite
def cranes_and_paths(draw):
    """Random crane parameters (two decades of masses, g from 1 to 25 m/s²) and a sine path
    of the load that stays below the trolley, with vertical accelerations up to ±0.6 g (the
    rope stays taut) and horizontal ones up to ±g per axis (the rope leans up to 55°), each
    axis moving at least a fifth of that."""
    unit = st.floats(0.2, 1.0)
    params = HoistParams(
        m_t=draw(st.floats(0.5, 50.0)),
        m_w=draw(st.floats(0.05, 10.0)),
        m_s=draw(st.floats(0.05, 10.0)),
        g=draw(st.floats(1.0, 25.0)),
    )
    g = params.g
    omega = np.array([draw(st.floats(0.3, 3.0)) for _ in range(3)])
    depth = draw(st.floats(0.5, 3.0))
    amp_h = [draw(unit) * g / omega[k] ** 2 * (1 if draw(st.booleans()) else -1) for k in (0, 1)]
    amp_z = draw(unit) * min(0.8 * depth, 0.6 * g / omega[2] ** 2)
    c0 = [draw(st.floats(-2.0, 2.0)), draw(st.floats(-2.0, 2.0)), -depth]
    phase = [draw(st.floats(0.0, 2 * np.pi)) for _ in range(3)]
    return params, SinePath(c0, [*amp_h, amp_z], omega, phase)


TIMES = np.linspace(0.0, 4.0, 41)


# -- along a moving path -----------------------------------------------------------------
@settings(max_examples=25)
@given(case=cranes_and_paths())
def test_the_flat_states_rates_are_their_time_derivatives(case):
    """The velocity entries are the positions' rates: ẋ_T, ẏ_T, L̇ and ẋ_AB, ẏ_AB."""
    params, path = case
    x, _, _, xdot = flat_along(params, path, TIMES)
    assert_close(x[:, VEL], xdot[:, POS])
    assert_close(x[:, SWAY_RATE], xdot[:, SWAY])


@settings(max_examples=25)
@given(case=cranes_and_paths())
def test_the_flat_states_and_inputs_satisfy_the_equations_of_motion(case):
    """HoistPlant.dynamics(x, u), the Lagrangian's, is the flat states' time derivative:
    the map's inputs make the crane follow the map's states, in all ten entries."""
    params, path = case
    x, u, _, xdot = flat_along(params, path, TIMES)
    plant = HoistPlant(params)
    model_xdot = np.array([plant.dynamics(x[k], u[k]) for k in range(len(TIMES))])
    assert_close(model_xdot, xdot)
    assert np.abs(xdot[:, 5]).max() > 1e-3 * np.abs(xdot).max()  # the rope really ran


@settings(max_examples=25)
@given(case=cranes_and_paths())
def test_the_model_puts_the_load_on_the_path_under_the_map_s_tension(case):
    """The model's kinematics (load_position) put the load of the flat state on the path,
    and the model's tension under the flat inputs is the map's; the trolley stays at the
    height 0 with no vertical motion (its vertical acceleration would need a force the
    rails do not give)."""
    params, path = case
    c, v, *_ = path.derivatives(TIMES)
    x, u, tension, _ = flat_along(params, path, TIMES)
    plant = HoistPlant(params)
    q = x[:, [0, 1, 2, 6, 7]]
    load = np.array(hoist_functions().load_position.map(len(q))(q.T)).T
    np.testing.assert_allclose(load, c, rtol=0, atol=1e-12 * (1 + np.abs(c).max()))
    model_tension = np.array([plant.tension(x[k], u[k]) for k in range(len(TIMES))])
    np.testing.assert_allclose(model_tension, tension, rtol=1e-9)
    assert np.all(tension > 0)
    # the load's velocity is the trolley's plus the offset's rate, horizontally
    np.testing.assert_allclose(
        x[:, 3:5] + x[:, SWAY_RATE], v[:, :2], atol=1e-12 * (1 + abs(v).max())
    )


# -- statics -----------------------------------------------------------------------------
PARAMS = HoistParams(m_t=10.0, m_w=2.0, m_s=1.5, g=9.81)
ZERO = np.zeros((1, 3))


@pytest.mark.parametrize("load", [(0.0, 0.0, -1.0), (0.7, -0.3, -0.3), (-2.0, 5.0, -2.0)])
def test_a_load_at_rest_hangs_right_below_the_trolley_held_by_the_winch(load):
    c = np.array([load])
    x, u, tension = hoist_flat_states(PARAMS, c, ZERO, ZERO, ZERO, ZERO)
    expected = np.zeros(10)
    expected[:2] = load[:2]  # the trolley right above the load
    expected[2] = -load[2]  # L = −c_z
    np.testing.assert_allclose(x[0], expected, atol=1e-15)
    np.testing.assert_allclose(u[0], [0.0, 0.0, -PARAMS.m_s * PARAMS.g], atol=1e-15)
    assert tension[0] == pytest.approx(PARAMS.m_s * PARAMS.g, rel=1e-15)
    # and the model agrees it stays so
    np.testing.assert_allclose(HoistPlant(PARAMS).dynamics(x[0], u[0]), 0.0, atol=1e-14)


def test_a_steady_horizontal_acceleration_leans_the_rope_by_atan_a_over_g():
    """The load and the trolley accelerating together at a: the rope leans back by
    atan(a/g) and lengthens to depth/cos, the tension is m_s√(g² + a²), the trolley's
    force moves both masses, (m_t + m_s) a, and the winch holds the tension."""
    a_x, depth, g, m_s = 1.5, 1.2, PARAMS.g, PARAMS.m_s
    c = np.array([[0.4, 0.0, -depth]])
    x, u, tension = hoist_flat_states(PARAMS, c, ZERO, np.array([[a_x, 0.0, 0.0]]), ZERO, ZERO)
    lean = np.arctan(a_x / g)
    assert x[0, 2] == pytest.approx(depth / np.cos(lean), rel=1e-14)
    assert x[0, 6] == pytest.approx(-x[0, 2] * np.sin(lean), rel=1e-14)  # the load trails
    assert tension[0] == pytest.approx(m_s * np.hypot(g, a_x), rel=1e-14)
    assert u[0, 0] == pytest.approx((PARAMS.m_t + m_s) * a_x, rel=1e-14)
    assert u[0, 2] == pytest.approx(-tension[0], rel=1e-14)


@pytest.mark.parametrize("a_z", [2.0, -3.0])
def test_a_steady_vertical_acceleration_changes_the_tension_and_the_winch_force(a_z):
    """Lifting at a_z (lowering for a_z < 0): T = m_s (g + a_z), L̈ = −a_z, so the winch
    pulls F_w = −m_w a_z − m_s (g + a_z)."""
    g, m_s, m_w = PARAMS.g, PARAMS.m_s, PARAMS.m_w
    c = np.array([[0.0, 0.0, -1.0]])
    x, u, tension = hoist_flat_states(PARAMS, c, ZERO, np.array([[0.0, 0.0, a_z]]), ZERO, ZERO)
    assert tension[0] == pytest.approx(m_s * (g + a_z), rel=1e-14)
    assert u[0, 2] == pytest.approx(-m_w * a_z - m_s * (g + a_z), rel=1e-14)
    xdot = HoistPlant(PARAMS).dynamics(x[0], u[0])
    assert xdot[5] == pytest.approx(-a_z, rel=1e-12)


# -- paths it refuses --------------------------------------------------------------------
def test_a_load_at_or_above_the_trolley_s_height_is_refused_naming_the_sample():
    c = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -0.5], [0.1, 0.0, 0.0], [0.0, 0.0, 0.2]])
    z = np.zeros_like(c)
    with pytest.raises(FlatMapError, match=r"sample 2: the load's height c_z = 0 m") as caught:
        hoist_flat_states(PARAMS, c, z, z, z, z)
    assert caught.value.index == 2
    assert isinstance(caught.value, ValueError)


@pytest.mark.parametrize("a_z", [-PARAMS.g, -1.5 * PARAMS.g])
def test_a_load_falling_at_g_or_faster_is_refused_the_rope_would_go_slack(a_z):
    c = np.tile([0.0, 0.0, -1.0], (3, 1))
    a = np.zeros((3, 3))
    a[1] = [2.0, 0.0, a_z]  # a horizontal acceleration does not hold the rope up
    z = np.zeros_like(c)
    with pytest.raises(FlatMapError, match=r"sample 1: .*a_z = .* is not above −g.*slack"):
        hoist_flat_states(PARAMS, c, z, a, z, z)
