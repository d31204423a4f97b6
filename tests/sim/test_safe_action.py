"""The rig's safe action (sim/safe_action.py): the inverted pole held upright by the
drive's LQR until commands return, the hanging load braked."""

from __future__ import annotations

import numpy as np
import pytest

import model
from model import NX, POS, SWAY, SWAY_RATE, VEL, PlantParams, SettingsError
from sim import HoldSettings, SimSettings, Simulator
from sim.safe_action import hold_gain

DT = 0.005
INVERTED = PlantParams()  # config/default.yaml's plant
#: The controller's default workspace (controller/settings.py), m.
WORKSPACE = (np.array([-1.0, -1.0, -0.5]), np.array([1.0, 1.0, 1.0]))


def disturbed(position, tilt_deg, direction_deg=0.0, velocity=(0.0, 0.0, 0.0), rate=0.0):
    """At ``position`` (m), the pole ``tilt_deg`` off vertical towards ``direction_deg``
    (from +x), falling away at ``rate`` m/s (sphere offset rate), the end-effector moving
    at ``velocity`` m/s."""
    x = np.zeros(NX)
    x[POS] = position
    x[VEL] = velocity
    towards = np.array([np.cos(np.radians(direction_deg)), np.sin(np.radians(direction_deg))])
    x[SWAY] = INVERTED.l * np.sin(np.radians(tilt_deg)) * towards
    x[SWAY_RATE] = rate * towards
    return tuple(x)


def sway(x) -> float:
    return float(model.sway_deg(x, INVERTED.l))


def braking(sim: Simulator, brake_gain: float) -> np.ndarray:
    """The former safe action, written here: gravity compensation and braking."""
    return np.array([0.0, 0.0, INVERTED.total_mass * INVERTED.g]) - brake_gain * sim.state[VEL]


#: Starts of a cut, and the largest sway the hold may reach from each, degrees: from
#: rest it never tips further; to stop a moving end-effector the pole must lean back.
STARTS = {
    "4° at rest": (disturbed((0.0, 0.0, 0.0), 4.0), 4.5),
    "5° diagonal and falling, off the origin": (
        disturbed((0.6, -0.4, 0.3), 5.0, 135.0, rate=0.05),
        5.5,
    ),
    "3° while moving at 0.5 m/s": (disturbed((-0.5, 0.2, 0.0), 3.0, -60.0, (0.5, 0.0, 0.0)), 8.0),
}


@pytest.mark.parametrize(("start", "sway_bound"), STARTS.values(), ids=STARTS.keys())
def test_the_inverted_pole_stays_upright_through_1_5_s_of_safe_action(start, sway_bound):
    """It stays within the workspace and within 0.35 m of the hold point, and settles."""
    settings = SimSettings(initial_state=start)
    sim = Simulator(INVERTED, settings, DT)
    hold = np.array(start)[POS]
    act = settings.actuator
    peak_sway, peak_offset = 0.0, 0.0
    for _ in range(round(1.5 / DT)):
        force = sim.safe_force()
        assert np.all(force >= act.force_min) and np.all(force <= act.force_max)
        sim.step_safe()
        assert sim.fault is None
        x = sim.state
        assert np.all(x[POS] > WORKSPACE[0]) and np.all(x[POS] < WORKSPACE[1])
        peak_sway = max(peak_sway, sway(x))
        peak_offset = max(peak_offset, float(np.linalg.norm(x[POS] - hold)))
    np.testing.assert_array_equal(sim.hold_point, hold)
    assert peak_sway < sway_bound
    assert peak_offset < 0.35
    assert sway(sim.state) < 0.5 and np.linalg.norm(sim.state[VEL]) < 0.2


def test_braking_alone_drops_the_same_pole():
    """Why the hold exists: the former safe action, from the first start, falls."""
    settings = SimSettings(initial_state=STARTS["4° at rest"][0])
    sim = Simulator(INVERTED, settings, DT)
    while sim.fault is None and sim.t < 1.5:
        sim.step(braking(sim, settings.brake_gain))
    assert sim.fault is not None and sim.fault.kind == "fall" and sim.t < 1.0


def test_the_gain_is_the_riccati_recursion_s_fixed_point_and_stabilises():
    """Against the LQR gain of the Riccati difference equation iterated here to convergence
    on the same discretised model and weights (not scipy's DARE)."""
    hold = HoldSettings()
    K = hold_gain(INVERTED, hold, DT)
    A, B = model.Plant(INVERTED).linearize()
    Ad, Bd = model.zoh(A, B, DT)
    q = np.zeros(NX)
    q[POS] = hold.position**-2
    q[VEL] = hold.velocity**-2
    q[SWAY] = (INVERTED.l * np.sin(np.radians(hold.sway_deg))) ** -2
    Q, R = np.diag(q), np.eye(3) / hold.force**2
    P = Q.copy()
    for _ in range(20000):
        gain = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Q + Ad.T @ P @ (Ad - Bd @ gain)
    np.testing.assert_allclose(K, gain, rtol=1e-6, atol=1e-9 * np.abs(gain).max())
    assert np.abs(np.linalg.eigvals(Ad - Bd @ K)).max() < 1.0


def test_a_command_replaces_the_safe_action_at_once_and_ends_the_hold():
    start = STARTS["4° at rest"][0]
    sim = Simulator(INVERTED, SimSettings(initial_state=start), DT)
    assert sim.hold_point is None
    for _ in range(100):
        sim.step_safe()
    np.testing.assert_array_equal(sim.hold_point, np.array(start)[POS])
    command = sim.safe_force() + np.array([1.5, -0.5, 0.2])  # a controller's first word
    sim.step(command)
    np.testing.assert_array_equal(sim.applied_force, command)  # no blend, no reset
    assert sim.hold_point is None
    moved = sim.state[POS]
    sim.step_safe()  # the next gap holds where the end-effector is then
    np.testing.assert_array_equal(sim.hold_point, moved)


def test_at_rest_upright_the_safe_action_is_gravity_compensation():
    """The delay line and the lag start from it: unchanged for a rig at rest."""
    for p in (INVERTED, PlantParams(configuration="hanging")):
        sim = Simulator(p, SimSettings(), DT)
        np.testing.assert_array_equal(sim.safe_force(), [0.0, 0.0, p.total_mass * p.g])


def test_the_hanging_load_is_braked_and_never_held():
    p = PlantParams(m_e=10.0, m_s=5.0, l=1.0, configuration="hanging")
    x0 = np.zeros(NX)
    x0[POS] = 0.3, 0.0, 0.0
    x0[VEL] = 0.4, -0.2, 0.0
    x0[SWAY] = p.l * np.sin(np.radians(8.0)), 0.0
    settings = SimSettings(initial_state=tuple(x0))
    sim = Simulator(p, settings, DT)
    act = settings.actuator
    for _ in range(round(3.0 / DT)):
        expected = np.array([0.0, 0.0, p.total_mass * p.g]) - settings.brake_gain * sim.state[VEL]
        # saturated like any command (here the weight, 147 N, is beyond force_max's 80 N)
        np.testing.assert_array_equal(sim.safe_force(), expected.clip(act.force_min, act.force_max))
        sim.step_safe()
    assert sim.fault is None
    assert sim.state[POS][0] > 0.3 + 0.05  # it stopped where the brake let it, not back at 0.3


@pytest.mark.parametrize(
    ("field", "value"), [("position", 0.0), ("velocity", -1.0), ("force", 0.0), ("sway_deg", 90)]
)
def test_hold_settings_refuse_bad_weights(field, value):
    with pytest.raises(SettingsError, match=field):
        HoldSettings(**{field: value})
