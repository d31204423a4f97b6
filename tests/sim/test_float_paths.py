"""The sim's per-step arithmetic on Python floats gives numpy's bits: the sway sensor's
geometry (model/geometry.py's per-state float forms against its numpy ones) and the
force drive's saturation (sim/drives.py against ``np.clip``), signed zeros included."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from model.geometry import sway_angle_values, sway_angles, sway_offset_values, sway_offsets
from sim.drives import _clipped


def bits(values) -> bytes:
    return np.asarray(values, dtype=float).tobytes()


@pytest.mark.parametrize("length", [0.5, 1.0, 2.37, 3])
def test_the_sway_angles_are_model_geometrys_to_the_bit(length):
    """Offsets all round the circle out to the horizontal pole (and just past it, where
    model.geometry clamps the height), plus the zeros."""
    rng = np.random.default_rng(30)
    radius = length * np.concatenate([rng.uniform(0, 1, 20_000), 1 - rng.uniform(0, 1e-6, 200)])
    direction = rng.uniform(0, 2 * np.pi, radius.size)
    offsets = np.stack([radius * np.cos(direction), radius * np.sin(direction)], axis=-1)
    offsets = np.concatenate([offsets, [[0.0, 0.0], [-0.0, 0.0], [0.0, -0.0], [length, 0.0]]])
    x = np.zeros((len(offsets), 10))
    x[:, 6:8] = offsets
    expected = sway_angles(x, length)
    got = [sway_angle_values(o, length) for o in offsets.tolist()]
    assert bits(got) == bits(expected)


@pytest.mark.parametrize("length", [0.5, 1.0, 2.37, 3])
def test_the_sway_offsets_are_model_geometrys_to_the_bit(length):
    rng = np.random.default_rng(31)
    angles = rng.uniform(-1.4, 1.4, (20_000, 2)) * rng.choice([1e-4, 1.0], (20_000, 1))
    angles = np.concatenate([angles, [[0.0, 0.0], [-0.0, 0.0], [0.0, -0.0]]])
    expected = sway_offsets(angles, length)
    got = [sway_offset_values(a, length) for a in angles.tolist()]
    assert bits(got) == bits(expected)


def test_the_force_saturation_is_numpys_clip_to_the_bit():
    """Ties at a limit, equal limits, signed zeros and infinities."""
    special = [0.0, -0.0, 1.0, -1.0, 2.5, np.inf, -np.inf]
    for value, low, high in itertools.product(special, repeat=3):
        expected = np.array([value] * 3).clip(np.array([low] * 3), np.array([high] * 3))
        assert bits(_clipped([value] * 3, ((low, high),) * 3)) == bits(expected)
