"""Fault detection: a fall, leaving the domain, a non-finite state; the frozen aftermath."""

from __future__ import annotations

import numpy as np
import pytest

import model
from model import NX, SWAY, VEL, PlantParams
from sim import Fault, SimSettings, Simulator, fault_of

DT = 0.005
INVERTED = PlantParams(configuration="inverted")


def tilted(p: PlantParams, deg: float) -> tuple[float, ...]:
    x = np.zeros(NX)
    x[SWAY] = p.l * np.sin(np.radians(deg)), 0.0
    return tuple(x)


def sway_deg(p: PlantParams, x: np.ndarray) -> float:
    return float(model.sway_deg(x, p.l))


def test_the_inverted_pole_falls_from_2_degrees_and_the_sim_freezes():
    p = INVERTED
    settings = SimSettings(initial_state=tilted(p, 2.0))
    sim = Simulator(p, settings, DT)
    u = np.array([0.0, 0.0, p.total_mass * p.g])
    last_good = sim.state
    while sim.fault is None:
        last_good = sim.state
        sim.step(u)
        assert sim.k < 1000, "the pole should fall within 5 s"
    fault = sim.fault
    assert fault.kind == "fall"
    assert fault.t == pytest.approx(sim.t)
    assert "fault_angle_deg = 60.00°" in fault.reason
    # The frozen state is the one before the bad step, still inside the limit.
    np.testing.assert_array_equal(sim.state, last_good)
    assert 50.0 < sway_deg(p, sim.state) < settings.fault_angle_deg
    # Time goes on; nothing integrates, pushes are ignored, the fault stays.
    k, frozen, applied = sim.k, sim.state, sim.applied_force
    sim.push([1.0, 0.0, 0.0])
    for _ in range(5):
        sim.step([10.0, -10.0, 50.0])
    assert sim.k == k + 5
    assert sim.t == pytest.approx(fault.t + 5 * DT)
    np.testing.assert_array_equal(sim.state, frozen)
    np.testing.assert_array_equal(sim.applied_force, applied)
    assert sim.fault is fault
    # Bad commands are still rejected after the fault.
    with pytest.raises(ValueError, match="non-finite"):
        sim.step([np.nan, 0.0, 0.0])


def test_a_smaller_fault_angle_trips_earlier():
    p = INVERTED
    u = np.array([0.0, 0.0, p.total_mass * p.g])

    def time_to_fault(angle_deg: float) -> float:
        sim = Simulator(p, SimSettings(initial_state=tilted(p, 2.0), fault_angle_deg=angle_deg), DT)
        while sim.fault is None:
            sim.step(u)
        return sim.fault.t

    assert time_to_fault(20.0) < time_to_fault(60.0)


def test_a_violent_push_gives_a_non_finite_fault_and_keeps_the_pushed_state():
    """A push that swings the pole past horizontal within one substep: the RK4 stages
    leave the coordinates' domain (sqrt of a negative) and the state turns NaN."""
    p = PlantParams(configuration="hanging")
    sim = Simulator(p, SimSettings(), DT)
    sim.push([1e3, 0.0, 0.0])
    pushed = sim.state
    assert np.all(np.isfinite(pushed)) and abs(pushed[8]) > 1e3
    sim.step([0.0, 0.0, p.total_mass * p.g])
    assert sim.fault is not None and sim.fault.kind == "non_finite"
    assert "non-finite" in sim.fault.reason
    np.testing.assert_array_equal(sim.state, pushed)


@pytest.mark.parametrize(
    ("x_ab", "y_ab", "kind"),
    [
        (0.0, 0.0, None),
        (0.5 * np.sin(np.radians(59.9)), 0.0, None),
        (0.0, 0.5 * np.sin(np.radians(60.1)), "fall"),
        (0.3, 0.4, "domain"),  # exactly l = 0.5 from the pivot: horizontal
        (0.4, 0.4, "domain"),
        (np.nan, 0.0, "non_finite"),
    ],
)
def test_fault_of_classifies_states(x_ab, y_ab, kind):
    x = np.zeros(NX)
    x[SWAY] = x_ab, y_ab
    fault = fault_of(x, 1.25, 0.5, np.radians(60.0))
    if kind is None:
        assert fault is None
    else:
        assert isinstance(fault, Fault) and fault.kind == kind and fault.t == 1.25
        assert "t = 1.2500 s" in fault.reason


def test_velocities_that_are_inf_are_non_finite_not_a_fall():
    x = np.zeros(NX)
    x[SWAY] = 0.49, 0.0  # beyond 60° as well: non-finite is reported first
    x[VEL] = np.inf, 0.0, 0.0
    fault = fault_of(x, 0.0, 0.5, np.radians(60.0))
    assert fault.kind == "non_finite" and "[3]" in fault.reason


@pytest.mark.parametrize(
    ("state", "match"),
    [
        ((0.0,) * 6 + (0.49, 0.0, 0.0, 0.0), "fall"),
        ((0.0,) * 6 + (0.5, 0.1, 0.0, 0.0), "pole length"),
        ((np.nan,) + (0.0,) * 9, "non-finite"),
    ],
)
def test_a_bad_initial_state_is_rejected_with_the_reason(state, match):
    with pytest.raises(ValueError, match=f"initial_state.*{match}"):
        Simulator(INVERTED, SimSettings(initial_state=state), DT)
