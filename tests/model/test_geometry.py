"""The geometry read off states: vectorised, and the same as the CasADi derivation's."""

from __future__ import annotations

import numpy as np
import pytest

from model import (
    POS,
    SWAY,
    SWAY_RATE,
    VEL,
    Plant,
    PlantParams,
    sphere_position,
    sway_angle,
    sway_deg,
)
from model.geometry import payload_point


def test_sphere_positions_are_a_pole_length_from_the_end_effector():
    states = np.zeros((2, 10))
    states[1, [0, 6, 7]] = [1.0, 0.3, 0.0]
    up = sphere_position(states, 0.5, 1.0)
    assert up == pytest.approx(np.array([[0.0, 0.0, 0.5], [1.3, 0.0, 0.4]]))
    assert sphere_position(states, 0.5, -1.0)[:, 2] == pytest.approx([-0.5, -0.4])


@pytest.mark.parametrize("configuration", ["inverted", "hanging"])
def test_one_state_or_many_agree_with_the_plants_own(configuration):
    params = PlantParams(l=0.7, configuration=configuration)
    plant = Plant(params)
    rng = np.random.default_rng(3)
    states = rng.normal(0.0, 0.2, (20, 10))
    for x in states:
        # The angle between the pole A→B of the CasADi derivation's sphere and the vertical.
        pole = plant.sphere_position(x) - x[POS]
        expected = np.arctan2(np.hypot(pole[0], pole[1]), abs(pole[2]))
        assert sway_angle(x, params.l) == pytest.approx(expected, abs=1e-12)
        np.testing.assert_allclose(
            sphere_position(x, params.l, params.sign), plant.sphere_position(x), atol=1e-15
        )
    np.testing.assert_allclose(sway_deg(states, params.l), np.degrees(sway_angle(states, 0.7)))
    assert sway_deg(states, params.l).shape == (20,)


@pytest.mark.parametrize("tilt_deg", [0.0, 5.0, 30.0, 60.0, 89.0])
def test_a_pole_tilted_by_an_angle_in_any_direction_has_that_sway_angle(tilt_deg):
    """States built from a tilt and an azimuth: the offset is l·sin(tilt) along it."""
    for azimuth in np.radians([0.0, 45.0, 120.0, 270.0]):
        x = np.zeros(10)
        x[SWAY] = 0.7 * np.sin(np.radians(tilt_deg)) * np.array([np.cos(azimuth), np.sin(azimuth)])
        assert sway_deg(x, 0.7) == pytest.approx(tilt_deg, abs=1e-9)


def test_the_payload_point_moves_with_the_sphere():
    params = PlantParams(m_e=10.0, m_s=5.0, l=1.0, configuration="hanging")
    x = np.array([0.1, 0.2, 0.3, 0.5, -0.2, 0.1, 0.05, -0.03, 0.4, 0.2])
    h = 1e-7
    c, v = payload_point(x, params.l, params.sign)
    x_next = x.copy()
    x_next[POS] += h * x[VEL]
    x_next[SWAY] += h * x[SWAY_RATE]
    c_next, _ = payload_point(x_next, params.l, params.sign)
    np.testing.assert_allclose((c_next - c) / h, v, atol=1e-6)
    np.testing.assert_allclose(c, sphere_position(x, 1.0, -1.0) + np.array([0, 0, 1.0]), atol=1e-15)


def test_the_projected_sway_angles_are_the_poles_direction_seen_along_each_axis():
    """A pole tilted by θ in a vertical plane at azimuth φ: seen along y, its angle from
    the vertical is atan(tan θ cos φ); along x, atan(tan θ sin φ). The offsets return."""
    from model.geometry import sway_angles, sway_offsets

    length = 0.8
    for theta, phi in ((0.3, 0.0), (0.2, 0.7), (0.5, -2.0), (1e-3, 1.0)):
        x = np.zeros(10)
        x[6] = length * np.sin(theta) * np.cos(phi)
        x[7] = length * np.sin(theta) * np.sin(phi)
        expected = np.arctan(np.tan(theta) * np.array([np.cos(phi), np.sin(phi)]))
        np.testing.assert_allclose(sway_angles(x, length), expected, atol=1e-12)
        np.testing.assert_allclose(sway_offsets(expected, length), x[6:8], atol=1e-12)
