"""The rig's sensors (sim/sensors.py): rates, latencies, noise, quantisation, dropouts and
unmeasured channels, against the true state they sample."""

from __future__ import annotations

import math

import numpy as np
import pytest

from model import PlantParams, SettingsError
from model.geometry import sway_angles
from model.sensors import Channel, Sensors
from sim import SimSettings, Simulator

DT = 0.005
HANGING = PlantParams(m_e=10.0, m_s=5.0, l=1.0, configuration="hanging")
SWAYING = (0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.1, -0.05, 0.0, 0.0)  # released off-vertical


def _run(sensors: Sensors, steps: int, seed: int = 3) -> list[tuple[float, np.ndarray, tuple]]:
    """Per step k: (t, the true state, the samples delivered), the plant swinging freely."""
    sim = Simulator(HANGING, SimSettings(initial_state=SWAYING, seed=seed), DT, sensors)
    rows = []
    for _ in range(steps):
        rows.append((sim.t, sim.state, sim.measure()))
        sim.step([0.0, 0.0, HANGING.total_mass * HANGING.g])
    return rows


def _of(rows, channel):
    """(delivery time, sample) of every sample of ``channel``."""
    return [(t, s) for t, _, samples in rows for s in samples if s.channel == channel]


def test_perfect_sensors_give_the_whole_true_state_every_step():
    for t, x, samples in _run(Sensors(), 50):
        assert [s.channel for s in samples] == ["position", "velocity", "sway", "sway_rate"]
        assert all(s.t == t for s in samples)
        np.testing.assert_allclose(np.concatenate([s.values for s in samples]), x, atol=1e-12)


def test_a_slow_late_channel_samples_at_its_rate_and_arrives_its_latency_later():
    sensors = Sensors(sway=Channel(rate_hz=25.0, latency_s=0.04))
    rows = _run(sensors, 400)
    truth = {round(t / DT): x for t, x, _ in rows}
    sway = _of(rows, "sway")
    measured = np.array([s.t for _, s in sway])
    np.testing.assert_allclose(np.diff(measured), 0.04, atol=1e-9)  # 25 Hz
    for arrived, s in sway:
        assert arrived == pytest.approx(s.t + 0.04)  # stamped when measured, 40 ms earlier
        np.testing.assert_allclose(s.values, truth[round(s.t / DT)][6:8], atol=1e-12)
    assert len(_of(rows, "position")) == 400  # the others at every step


def test_the_sway_noise_is_an_angle_and_the_quantum_rounds_the_angle():
    std_deg = 0.1
    rows = _run(Sensors(sway=Channel(std=std_deg)), 4000)
    truth = {round(t / DT): x for t, x, _ in rows}
    errors = np.array(
        [
            sway_angles(np.r_[np.zeros(6), s.values, 0.0, 0.0], HANGING.l)
            - sway_angles(truth[round(s.t / DT)], HANGING.l)
            for _, s in _of(rows, "sway")
        ]
    )
    np.testing.assert_allclose(errors.std(axis=0), math.radians(std_deg), rtol=0.05)
    assert abs(errors.mean()) < 0.1 * math.radians(std_deg)
    quantum = 0.05
    for _, s in _of(_run(Sensors(sway=Channel(quantum=quantum)), 200), "sway"):
        angles = np.degrees(sway_angles(np.r_[np.zeros(6), s.values, 0.0, 0.0], HANGING.l))
        np.testing.assert_allclose(angles / quantum, np.round(angles / quantum), atol=1e-6)


def test_dropouts_lose_their_share_and_an_unmeasured_channel_never_comes():
    sensors = Sensors(velocity=Channel(dropout=0.2), sway_rate=Channel(measured=False))
    rows = _run(sensors, 5000)
    assert not _of(rows, "sway_rate")
    assert len(_of(rows, "velocity")) / 5000 == pytest.approx(0.8, abs=0.02)


def test_the_presets_are_what_their_datasheets_say():
    camera = Sensors(preset="crane_camera")
    assert camera.channel("sway").rate_hz == 25.0
    assert camera.channel("sway").latency_s == 0.04
    assert camera.channel("sway").std == pytest.approx(math.radians(0.1))
    assert not camera.channel("sway_rate").measured
    encoder = Sensors(preset="pivot_encoder")
    assert encoder.channel("sway").quantum == pytest.approx(math.radians(0.05))
    assert encoder.channel("sway").rate_hz == 0.0  # the control rate
    overridden = Sensors(preset="crane_camera", sway=Channel(std=0.2))
    assert overridden.channel("sway").std == pytest.approx(math.radians(0.2))
    assert overridden.channel("sway").latency_s == 0.04  # the rest stays the preset's


def test_bad_sensor_settings_are_refused_with_their_field():
    with pytest.raises(SettingsError, match="dropout"):
        Channel(dropout=1.0)
    with pytest.raises(SettingsError, match="latency_s"):
        Channel(latency_s=-0.01)
    with pytest.raises(SettingsError, match="preset"):
        Sensors(preset="lidar")
    with pytest.raises(SettingsError, match="position or velocity"):
        Sensors(position=Channel(measured=False), velocity=Channel(measured=False))


@pytest.mark.parametrize(
    ("name", "most"), [("position", 1.0), ("sway", 30.0), ("sway_rate", 300.0)]
)
def test_a_datasheet_coarser_than_any_sensor_is_refused_not_overflowed(name, most):
    """1e308 of noise squared overflowed in the filter's set-up (an OverflowError, not a
    config error); the bound is far beyond any real sensor and the value at it holds."""
    for attribute in ("std", "quantum"):
        with pytest.raises(SettingsError, match=rf"{name}\.{attribute}.*at most"):
            Sensors(**{name: Channel(**{attribute: 1e308})})
        Sensors(**{name: Channel(**{attribute: most})})
