"""Disturbances on the sphere: scheduled impulses, wind (constant and gust), force noise
(the sensors: tests/sim/test_sensors.py)."""

from __future__ import annotations

import numpy as np
import pytest

from model import NX, POS, SWAY, SWAY_RATE, VEL, PlantParams
from sim import Impulse, NoiseSettings, SimSettings, Simulator, WindSettings

DT = 0.005
HANGING = PlantParams(configuration="hanging")


def momentum(p: PlantParams, x: np.ndarray) -> np.ndarray:
    """Horizontal momentum (m_e+m_s) ẋ_A + m_s ẋ_AB (2,), N·s."""
    return p.total_mass * x[VEL][:2] + p.m_s * x[SWAY_RATE]


def held(p: PlantParams, x: np.ndarray, kp: float = 2000.0, kd: float = 150.0) -> np.ndarray:
    """A stiff PD holding the end-effector at the origin, on top of gravity compensation."""
    return np.array([0.0, 0.0, p.total_mass * p.g]) - kp * x[POS] - kd * x[VEL]


def test_scheduled_impulses_apply_once_in_the_step_whose_interval_holds_them():
    p = HANGING
    impulses = (Impulse(t=0.1, impulse=(0.02, 0.0, 0.0)), Impulse(t=0.0123, impulse=(0, -0.01, 0)))
    sim = Simulator(p, SimSettings(impulses=impulses), DT)
    u = np.array([0.0, 0.0, p.total_mass * p.g])
    jumps = {}
    for _ in range(60):
        before = momentum(p, sim.state)
        t0 = sim.t
        sim.step(u)
        change = momentum(p, sim.state) - before
        if np.any(np.abs(change) > 1e-12):
            jumps[round(t0 / DT)] = change
    # 0.0123 lies in (0.010, 0.015] (step 2); 0.1 lies in (0.095, 0.100] (step 19).
    assert sorted(jumps) == [2, 19]
    np.testing.assert_allclose(jumps[2], [0.0, -0.01], atol=1e-12)
    np.testing.assert_allclose(jumps[19], [0.02, 0.0], atol=1e-12)


def test_impulses_at_the_same_time_both_apply():
    p = HANGING
    same = (Impulse(t=0.02, impulse=(0.01, 0, 0)), Impulse(t=0.02, impulse=(0.02, 0.01, 0)))
    sim = Simulator(p, SimSettings(impulses=same), DT)
    for _ in range(5):
        sim.step([0.0, 0.0, p.total_mass * p.g])
    np.testing.assert_allclose(momentum(p, sim.state), [0.03, 0.01], atol=1e-12)


def test_a_non_finite_scheduled_impulse_is_rejected_by_name():
    bad = (Impulse(t=0.1, impulse=(0.0, 0.0, 0.0)), Impulse(t=0.05, impulse=(np.nan, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"impulses\[1\]\.impulse"):
        Simulator(HANGING, SimSettings(impulses=bad), DT)


def test_an_impulse_at_time_zero_is_applied_in_the_first_step():
    p = HANGING
    sim = Simulator(p, SimSettings(impulses=(Impulse(t=0.0, impulse=(0.01, 0, 0)),)), DT)
    sim.step([0.0, 0.0, p.total_mass * p.g])
    np.testing.assert_allclose(momentum(p, sim.state), [0.01, 0.0], atol=1e-12)


def test_constant_wind_tilts_the_held_pendulum_to_tan_theta_f_over_msg():
    """Wind F on x from 0.5 s: the load swings about tan θ = F / (m_s g); the end-effector
    is held by a stiff PD. Released from rest, it swings from 0 to about 2θ and back, so
    the midpoint of its swing is the equilibrium."""
    p = HANGING
    force = 0.2
    wind = WindSettings(force=(force, 0.0, 0.0), start_s=0.5)
    sim = Simulator(p, SimSettings(wind=wind), DT)
    xs = []
    for _ in range(int(4.0 / DT)):
        sim.step(held(p, sim.state))
        xs.append(sim.state[SWAY][0])
        np.testing.assert_array_equal(sim.sphere_force, [force, 0, 0] if sim.t > 0.5 else 0)
    xs = np.array(xs)
    assert np.all(xs[: int(0.5 / DT)] == 0.0)  # nothing before start_s
    theta = np.arctan(force / (p.m_s * p.g))
    assert (xs.max() + xs.min()) / 2 == pytest.approx(p.l * np.sin(theta), rel=0.02)
    assert xs.max() == pytest.approx(2 * p.l * np.sin(theta), rel=0.03)


def test_the_wind_equilibrium_is_a_rest_state():
    p = HANGING
    force, kp = 0.5, 2000.0
    theta = np.arctan(force / (p.m_s * p.g))
    x0 = np.zeros(NX)
    x0[POS] = (force / kp, 0.0, 0.0)  # the PD pushes back with −F
    x0[SWAY] = (p.l * np.sin(theta), 0.0)
    sim = Simulator(
        p, SimSettings(wind=WindSettings(force=(force, 0, 0)), initial_state=tuple(x0)), DT
    )
    for _ in range(400):
        sim.step(held(p, sim.state, kp=kp))
    np.testing.assert_allclose(sim.state, x0, rtol=0, atol=1e-9)


def test_gust_is_an_ornstein_uhlenbeck_process_of_the_set_std_and_time():
    std, tau = 0.02, 0.05  # small: the undamped load must not be pumped into a fall
    wind = WindSettings(gust_std=std, gust_time_s=tau)
    sim = Simulator(HANGING, SimSettings(wind=wind, seed=3), DT)
    forces = []
    for _ in range(20000):
        sim.step(held(HANGING, sim.state))
        forces.append(sim.sphere_force)
    assert sim.fault is None
    f = np.array(forces)
    assert np.all(f[:, 2] == 0)  # horizontal gusts only
    np.testing.assert_allclose(f[:, :2].std(axis=0), std, rtol=0.06)
    np.testing.assert_allclose(f[:, :2].mean(axis=0), 0, atol=0.3 * std)
    lag1 = [np.corrcoef(f[:-1, i], f[1:, i])[0, 1] for i in range(2)]
    np.testing.assert_allclose(lag1, np.exp(-DT / tau), atol=0.01)
    assert abs(np.corrcoef(f[:, 0], f[:, 1])[0, 1]) < 0.1  # independent axes


def test_force_noise_adds_to_the_applied_force_with_the_set_std():
    noise = NoiseSettings(force=(0.5, 0.0, 1.0))
    sim = Simulator(HANGING, SimSettings(noise=noise, seed=5), DT)
    applied = []
    for _ in range(5000):
        command = held(HANGING, sim.state)
        sim.step(command)
        applied.append(sim.applied_force - np.clip(command, -60, 80))
    residual = np.array(applied)
    np.testing.assert_allclose(residual.std(axis=0), [0.5, 0.0, 1.0], rtol=0.05, atol=1e-12)
