"""The simulator's integration, actuator chain, input checks and determinism."""

from __future__ import annotations

import numpy as np
import pytest

from model import NX, POS, SWAY, SWAY_RATE, VEL, Plant, PlantParams
from model.sensors import Channel, Sensors
from sim import ActuatorSettings, NoiseSettings, SimSettings, Simulator

DT = 0.005


def gravity_compensation(p: PlantParams) -> np.ndarray:
    return np.array([0.0, 0.0, p.total_mass * p.g])


def sway_state(p: PlantParams, deg_x: float, deg_y: float = 0.0) -> tuple[float, ...]:
    """At rest at the origin with the pole tilted by deg_x about y and deg_y about x."""
    x = np.zeros(NX)
    x[SWAY] = p.l * np.sin(np.radians([deg_x, deg_y]))
    return tuple(x)


def test_default_settings_match_the_stated_step():
    """The energy bound below is stated for dt 5 ms and 10 substeps: the defaults."""
    assert SimSettings().substeps == 10


def energy_drift(p: PlantParams, sim: Simulator, u: np.ndarray) -> tuple[float, int]:
    """Largest |ΔE'| / (m_s g l) while stepping with constant u until a fault or 10 s,
    where E' = T + V − u·r_A (a constant force has potential −u·r_A); and the steps."""
    plant = Plant(p)

    def invariant(x):
        return plant.energy(x) - u @ x[POS]

    e0 = invariant(sim.state)
    drift, steps = 0.0, 0
    while sim.fault is None and steps < int(10.0 / DT):
        sim.step(u)
        drift = max(drift, abs(invariant(sim.state) - e0) / (p.m_s * p.g * p.l))
        steps += 1
    return drift, steps


def test_energy_is_conserved_hanging_for_10_s():
    """A 30° swing with the end-effector free: conserved to 1e-6 over 10 s."""
    p = PlantParams(configuration="hanging")
    sim = Simulator(p, SimSettings(initial_state=sway_state(p, 30.0, 10.0)), DT)
    drift, steps = energy_drift(p, sim, gravity_compensation(p))
    assert sim.fault is None and steps == 2000
    assert drift < 1e-9  # the requirement is 1e-6; measured ~1e-13 (hanging), ~1e-11 (inverted)


def test_energy_is_conserved_in_free_fall():
    """u = 0: the whole rig falls ½ g t² ≈ 490 m in 10 s; T + V is still conserved."""
    p = PlantParams(configuration="hanging")
    x0 = np.array(sway_state(p, 20.0))
    x0[SWAY_RATE.start] = 0.01  # a slow spin, which free fall does not stop
    sim = Simulator(p, SimSettings(initial_state=tuple(x0)), DT)
    drift, steps = energy_drift(p, sim, np.zeros(3))
    assert sim.fault is None and steps == 2000
    assert sim.state[POS][2] < -400
    assert drift < 1e-9  # the requirement is 1e-6; measured ~1e-13 (hanging), ~1e-11 (inverted)


def test_energy_is_conserved_inverted_until_the_fall():
    """The inverted pole falls from 2° to just before fault_angle under gravity
    compensation: conserved to 1e-6 over the whole fall."""
    p = PlantParams(configuration="inverted")
    sim = Simulator(p, SimSettings(initial_state=sway_state(p, 2.0, 1.0)), DT)
    drift, steps = energy_drift(p, sim, gravity_compensation(p))
    assert sim.fault is not None and sim.fault.kind == "fall"
    assert steps > 100  # the bound covers real motion
    assert drift < 1e-9  # the requirement is 1e-6; measured ~1e-13 (hanging), ~1e-11 (inverted)


def test_hanging_impulse_response_has_the_small_angle_period():
    """Free end-effector (u = gravity compensation on z only): the sway period is
    2π / sqrt(g (m_e+m_s) / (m_e l)) within 1 %."""
    p = PlantParams(m_e=2.0, m_s=0.2, l=0.5, configuration="hanging")
    sim = Simulator(p, SimSettings(), DT)
    sim.push([0.005, 0.0, 0.0])
    u = gravity_compensation(p)
    xs = []
    for _ in range(int(8.0 / DT)):
        sim.step(u)
        xs.append(sim.state[SWAY][0])
    xs = np.array(xs)
    assert 0.001 < np.max(np.abs(xs)) < 0.02  # a small, real swing
    i = np.flatnonzero(np.sign(xs[:-1]) != np.sign(xs[1:]))
    # Linear interpolation of each zero crossing; times measured from step 1's end.
    crossings = (i + xs[i] / (xs[i] - xs[i + 1])) * DT
    assert len(crossings) >= 10
    period = 2 * np.mean(np.diff(crossings))
    expected = 2 * np.pi / p.natural_frequency
    assert period == pytest.approx(expected, rel=0.01)


def test_horizontal_momentum_is_conserved_and_an_impulse_adds_exactly_p():
    p = PlantParams(configuration="hanging")
    sim = Simulator(p, SimSettings(initial_state=sway_state(p, 20.0, -15.0)), DT)

    def momentum():
        x = sim.state
        return p.total_mass * x[VEL][:2] + p.m_s * x[SWAY_RATE]

    u = gravity_compensation(p)
    m0 = momentum()
    for _ in range(400):
        sim.step(u)
        np.testing.assert_allclose(momentum(), m0, rtol=0, atol=1e-12)
    impulse = np.array([0.03, -0.02, 0.01])
    sim.push(impulse)
    np.testing.assert_allclose(momentum() - m0, impulse[:2], rtol=0, atol=1e-12)
    for _ in range(200):
        sim.step(u)
    np.testing.assert_allclose(momentum() - m0, impulse[:2], rtol=0, atol=1e-12)


def test_the_hanging_load_s_safe_force_is_gravity_compensation_minus_velocity_braking():
    p = PlantParams(m_e=1.5, m_s=0.3, configuration="hanging")
    x = np.zeros(NX)
    x[VEL] = [0.2, -0.1, 0.05]
    sim = Simulator(p, SimSettings(initial_state=tuple(x), brake_gain=10.0), DT)
    np.testing.assert_allclose(sim.safe_force(), [-2.0, 1.0, 1.8 * 9.81 - 0.5])


def test_huge_commands_are_saturated_at_the_limits():
    p = PlantParams(configuration="hanging")
    act = ActuatorSettings()
    sim = Simulator(p, SimSettings(actuator=act), DT)
    sim.step([1e308, 1e308, 1e308])
    np.testing.assert_array_equal(sim.applied_force, act.force_max)
    sim.step([-1e308, -1e308, -1e308])
    np.testing.assert_array_equal(sim.applied_force, act.force_min)
    assert np.all(np.isfinite(sim.state))
    sim.step([5.0, -7.0, 30.0])
    np.testing.assert_array_equal(sim.applied_force, [5.0, -7.0, 30.0])


@pytest.mark.parametrize(("delay_s", "steps"), [(0.02, 4), (0.0212, 4), (0.0, 0)])
def test_a_command_step_appears_after_the_delay_rounded_to_whole_steps(delay_s, steps):
    p = PlantParams(configuration="hanging")
    settings = SimSettings(actuator=ActuatorSettings(delay_s=delay_s))
    sim = Simulator(p, settings, DT)
    initial = sim.safe_force()
    command = np.array([3.0, -2.0, 25.0])
    applied = []
    for _ in range(steps + 3):
        sim.step(command)
        applied.append(sim.applied_force)
    for a in applied[:steps]:
        np.testing.assert_array_equal(a, initial)
    for a in applied[steps:]:
        np.testing.assert_array_equal(a, command)


def test_first_order_lag_reaches_63_percent_at_one_time_constant():
    """Each step's applied force is the exact mean of 1 − exp(−t/τ) over that step."""
    tau = 0.05
    p = PlantParams(configuration="hanging")
    sim = Simulator(p, SimSettings(actuator=ActuatorSettings(lag_s=tau)), DT)
    gc = gravity_compensation(p)
    jump = np.array([10.0, 0.0, 0.0])
    fraction = []
    for _ in range(40):
        sim.step(gc + jump)
        fraction.append((sim.applied_force - gc)[0] / jump[0])
    ends = np.arange(1, 41) * DT
    exact = 1 - tau / DT * (np.exp(-(ends - DT) / tau) - np.exp(-ends / tau))
    np.testing.assert_allclose(fraction, exact, rtol=0, atol=1e-12)
    n = round(tau / DT)  # the step ending at t = τ and the one after bracket 63.2 %
    assert fraction[n - 1] < 1 - np.exp(-1) < fraction[n]
    assert fraction[n - 1] == pytest.approx(1 - np.exp(-1), abs=0.04)
    np.testing.assert_allclose(sim.applied_force[1:], gc[1:])


@pytest.mark.parametrize(
    "bad",
    [
        [np.nan, 0.0, 20.0],
        [0.0, np.inf, 20.0],
        [0.0, 0.0, -np.inf],
        [0.0, 0.0],
        [0.0, 0.0, 20.0, 0.0],
        [[0.0, 0.0, 20.0]],
        "abc",
        None,
    ],
)
def test_bad_commands_raise_and_leave_everything_unchanged(bad):
    p = PlantParams(configuration="hanging")
    sim = Simulator(p, SimSettings(initial_state=sway_state(p, 5.0)), DT)
    sim.step(gravity_compensation(p))
    before = (sim.state, sim.t, sim.k, sim.applied_force)
    with pytest.raises(ValueError, match="force command u"):
        sim.step(bad)
    np.testing.assert_array_equal(sim.state, before[0])
    assert (sim.t, sim.k) == before[1:3]
    np.testing.assert_array_equal(sim.applied_force, before[3])


def test_bad_impulses_raise():
    sim = Simulator(PlantParams(), SimSettings(), DT)
    for bad in ([np.nan, 0, 0], [1.0, 2.0]):
        with pytest.raises(ValueError, match="impulse"):
            sim.push(bad)
    np.testing.assert_array_equal(sim.state, np.zeros(NX))


NOISY_SENSORS = Sensors(
    position=Channel(std=1e-3), sway=Channel(std=0.1, rate_hz=50.0, latency_s=0.02)
)


def run(settings: SimSettings, steps: int = 200) -> list[tuple]:
    """Per step: (true state, the samples delivered, the applied force)."""
    p = PlantParams(configuration="hanging")
    sim = Simulator(p, settings, DT, NOISY_SENSORS)
    rows = []
    for k in range(steps):
        sim.step([np.sin(0.05 * k), 0.5 * np.cos(0.03 * k), 21.582])
        rows.append((tuple(sim.state), sim.measure(), tuple(sim.applied_force)))
    return rows


def test_same_seed_is_bit_identical_and_another_seed_differs():
    noisy = SimSettings(
        seed=7,
        noise=NoiseSettings(force=(0.5, 0.5, 0.5)),
        actuator=ActuatorSettings(lag_s=0.02, delay_s=0.01),
    )
    a, b = run(noisy), run(noisy)
    assert a == b
    c = run(SimSettings(**{**noisy.__dict__, "seed": 8}))
    assert [row[0] for row in a] != [row[0] for row in c]


def test_reading_the_sensor_does_not_change_the_plant():
    p = PlantParams(configuration="hanging")
    settings = SimSettings(noise=NoiseSettings(force=(0.3, 0.3, 0.3)))
    a, b = Simulator(p, settings, DT, NOISY_SENSORS), Simulator(p, settings, DT)
    for k in range(100):
        for _ in range(k % 3):
            a.measure()
        a.step([0.0, 0.0, 21.582])
        b.step([0.0, 0.0, 21.582])
    assert np.array_equal(a.state, b.state)


def test_constructor_rejects_bad_dt():
    for dt in (0.0, -0.01, np.nan):
        with pytest.raises(ValueError, match="dt"):
            Simulator(PlantParams(), SimSettings(), dt)
