"""The hoisting crane in the simulator (sim/plants.py's HoistingCrane): its step (compiled ==
CasADi, RK4 of model/hoist.py), rest, energy and work, the load's impulse and wind through the
load Jacobian, slack rope, the winch's range, faults with the current rope length, the safe
action and the sensors on [x_T, y_T, L]."""

from __future__ import annotations

import numpy as np
import pytest

import model
from model import NX, POS, SWAY, SWAY_RATE, VEL, SettingsError
from model.hoist import LENGTH, LENGTH_RATE, HoistParams, HoistPlant
from model.sensors import Channel, Sensors
from sim import ActuatorSettings, Impulse, PlantOverrides, SimSettings, Simulator, WindSettings
from sim.faults import rope_fault_of
from sim.integrator import casadi_step, compiled_step, find_compiler, step_function
from tests.model.rk4 import rk4_step

DT = 0.005
SUBSTEPS = 10
CRANE = HoistParams()  # 10 kg trolley, 1 kg drum, 1 kg load, 0.3 .. 2 m of rope
HOLD = np.array([0.0, 0.0, -CRANE.m_s * CRANE.g])  # the winch holding the load at rest
ACTUATOR = ActuatorSettings(force_min=(-60.0, -60.0, -60.0), force_max=(60.0, 60.0, 60.0))


def hanging(length=1.5, tilt_deg=0.0, **entries) -> tuple[float, ...]:
    """At rest at the origin on ``length`` m of rope, tilted ``tilt_deg`` towards +x; other
    state entries by index name (``v_t=(vx, vy)``, ``l_dot=…``, ``rate=(…, …)``)."""
    x = np.zeros(NX)
    x[LENGTH] = length
    x[SWAY] = length * np.sin(np.radians(tilt_deg)), 0.0
    x[3:5] = entries.get("v_t", (0.0, 0.0))
    x[LENGTH_RATE] = entries.get("l_dot", 0.0)
    x[SWAY_RATE] = entries.get("rate", (0.0, 0.0))
    return tuple(x)


def crane(x0, **settings) -> Simulator:
    return Simulator(CRANE, SimSettings(initial_state=x0, actuator=ACTUATOR, **settings), DT)


# -- the step ----------------------------------------------------------------------------------
def random_inputs(rng: np.random.Generator, p: HoistParams, dt: float):
    """A rope of 0.4–2.5 m up to 50° off vertical and moving, forces of tens of N."""
    x = np.zeros(NX)
    length = rng.uniform(0.4, 2.5)
    x[POS] = *rng.uniform(-1, 1, 2), length
    x[VEL] = rng.uniform(-2, 2, 3)
    angle, direction = rng.uniform(0, np.radians(50)), rng.uniform(0, 2 * np.pi)
    x[SWAY] = length * np.sin(angle) * np.array([np.cos(direction), np.sin(direction)])
    x[SWAY_RATE] = rng.uniform(-1, 1, 2)
    u = np.array([0.0, 0.0, -p.m_s * p.g]) + rng.uniform(-40, 40, 3)
    f_s = rng.uniform(-2, 2, 3)
    return x, u, f_s, np.array(p.as_vector()), np.array([dt])


def evaluate(function, args) -> np.ndarray:
    return np.array(function(*args)).reshape(-1)


PARAMS = [CRANE, HoistParams(m_t=40.0, m_w=3.0, m_s=8.0, g=9.7)]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One cache for the module: the hoist's library built once."""
    return tmp_path_factory.mktemp("cache")


@pytest.mark.parametrize("p", PARAMS, ids=lambda p: f"m_t={p.m_t}")
def test_the_compiled_hoist_step_gives_the_bits_of_casadis(p, cache):
    compiler = find_compiler()
    if compiler is None:
        pytest.skip("no C compiler on this machine: only the CasADi form runs")
    compiled = compiled_step("hoist", SUBSTEPS, tuple(compiler), cache)
    reference = casadi_step("hoist", SUBSTEPS)
    rng = np.random.default_rng(30)
    for _ in range(300):
        args = random_inputs(rng, p, rng.choice([0.001, 0.005, 0.02]))
        a, b = evaluate(compiled, args), evaluate(reference, args)
        assert np.all(np.isfinite(a))
        np.testing.assert_array_equal(a, b)


def test_the_hoist_step_is_rk4_of_the_derived_dynamics():
    plant = HoistPlant(CRANE)
    rng = np.random.default_rng(31)
    step, _ = step_function("hoist", SUBSTEPS)
    assert step.name() == f"sim_step_hoist_{SUBSTEPS}"
    for _ in range(20):
        x, u, f_s, params, dt = random_inputs(rng, CRANE, 0.005)
        h, xi = dt[0] / SUBSTEPS, x.copy()
        for _ in range(SUBSTEPS):
            xi = rk4_step(lambda z: plant.dynamics(z, u, f_s), xi, h)  # noqa: B023
        np.testing.assert_allclose(evaluate(step, (x, u, f_s, params, dt)), xi, rtol=0, atol=1e-12)


def test_without_a_compiler_the_crane_steps_in_casadi_with_the_same_bits(monkeypatch, tmp_path):
    if find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    x0 = hanging(1.2, 10.0, v_t=(0.3, 0.1), l_dot=0.2)
    compiled = crane(x0)
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    fallback = crane(x0)
    assert (compiled.integrator, fallback.integrator) == ("compiled", "casadi")
    for k in range(100):
        u = HOLD + np.array([3.0 * np.sin(k / 10), -2.0, 1.5])
        compiled.step(u)
        fallback.step(u)
    np.testing.assert_array_equal(compiled.state, fallback.state)
    assert compiled.fault is None and not np.array_equal(compiled.state, x0)


# -- rest, energy and work ---------------------------------------------------------------------
def test_a_crane_at_rest_with_the_winch_holding_stays_at_rest():
    x0 = hanging(1.5)
    sim = crane(x0)
    for _ in range(round(2.0 / DT)):
        sim.step(HOLD)
    assert sim.fault is None
    np.testing.assert_allclose(sim.state, x0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sim.applied_force, HOLD)


def test_the_energy_changes_by_the_drives_and_the_winchs_work_over_a_free_swing():
    """Forces that change every step: with u held over a step, its work there is exactly
    u·Δ(x_T, y_T, L); summed over 4 s it equals the change of T + V to RK4 accuracy, while
    the rope runs between 1.14 and 1.47 m and the load swings 20° in x and y."""
    plant = HoistPlant(CRANE)
    sim = crane(hanging(1.2, 20.0, rate=(0.0, 0.3)))
    energy0 = plant.energy(sim.state)
    work, works, misses, lengths = 0.0, [], [], []
    for k in range(round(4.0 / DT)):
        t = k * DT
        u = 1.05 * HOLD + np.array([8 * np.sin(2 * t), -5 * np.cos(3 * t), 2 * np.cos(3 * t)])
        before = sim.state[POS]
        sim.step(u)
        work += sim.applied_force @ (sim.state[POS] - before)
        works.append(work)
        misses.append(plant.energy(sim.state) - energy0 - work)
        lengths.append(sim.state[LENGTH])
    assert sim.fault is None and np.ptp(lengths) > 0.3
    assert np.ptp(works) > 1.0  # real work done, of both signs along the way
    assert np.max(np.abs(misses)) < 1e-8 * (CRANE.m_s * CRANE.g * 1.2)


# -- the load's impulse and the wind, through the load Jacobian ---------------------------------
def horizontal_momentum(x: np.ndarray) -> np.ndarray:
    """(m_t + m_s) v_T + m_s (ẋ_AB, ẏ_AB), (2,) N·s."""
    return (CRANE.m_t + CRANE.m_s) * x[3:5] + CRANE.m_s * x[SWAY_RATE]


def test_an_impulse_on_the_load_moves_it_and_the_drum():
    """Horizontal: the momentum jumps by P. Vertical, hanging straight: the load and the drum
    move together (the rope a rod), L̇ jumps by −P_z/(m_s + m_w)."""
    sim = crane(hanging(1.5), impulses=(Impulse(t=0.02, impulse=(0.3, -0.2, 0.0)),))
    for _ in range(3):
        sim.step(HOLD)
    before = sim.state
    sim.step(HOLD)
    np.testing.assert_allclose(
        horizontal_momentum(sim.state) - horizontal_momentum(before), [0.3, -0.2], atol=1e-12
    )
    up = crane(hanging(1.5))
    up.push([0.0, 0.0, 0.4])
    assert up.state[LENGTH_RATE] == pytest.approx(-0.4 / (CRANE.m_s + CRANE.m_w), rel=1e-12)
    np.testing.assert_array_equal(up.state[[3, 4, 8, 9]], 0.0)


def test_the_wind_on_the_load_gives_the_whole_crane_its_momentum():
    """A constant horizontal wind on the load and no trolley force: the crane's horizontal
    momentum grows by f·t (RK4 keeps a linear invariant exactly, up to rounding)."""
    wind = (0.5, -0.3, 0.0)
    sim = crane(hanging(1.5), wind=WindSettings(force=wind))
    for _ in range(400):
        sim.step(HOLD)
    assert sim.fault is None
    np.testing.assert_array_equal(sim.sphere_force, wind)
    np.testing.assert_allclose(
        horizontal_momentum(sim.state), np.array(wind[:2]) * sim.t, rtol=1e-12
    )


# -- faults ------------------------------------------------------------------------------------
def test_paying_out_faster_than_free_fall_is_a_slack_rope_fault():
    """F_w = 3 m_w g > m_w g: the drum alone would run faster than the load falls; the rope's
    tension m_s (m_w g − F_w)/(m_w + m_s) = −m_s m_w g is negative from the first step."""
    x0 = hanging(1.0)
    sim = crane(x0)
    sim.step([0.0, 0.0, 3.0 * CRANE.m_w * CRANE.g])
    assert sim.fault is not None and sim.fault.kind == "slack_rope"
    assert "tension -9." in sim.fault.reason and "F_w = 29.43 N" in sim.fault.reason
    assert "t = 0.0050 s" in sim.fault.reason
    np.testing.assert_array_equal(sim.state, x0)  # the last good state, frozen


def test_a_winch_paying_out_gently_keeps_the_rope_taut():
    """F_w = 0.5 m_w g: the rope runs out under the load, the tension stays positive."""
    sim = crane(hanging(1.0))
    for _ in range(100):
        sim.step([0.0, 0.0, 0.5 * CRANE.m_w * CRANE.g])
    assert sim.fault is None and sim.state[LENGTH_RATE] > 0.3


@pytest.mark.parametrize(
    ("force", "stop"), [(-2.0 * CRANE.m_s * CRANE.g, CRANE.length_min), (0.0, CRANE.length_max)]
)
def test_the_winchs_range_is_an_end_stop(force, stop):
    """Hauling in reaches length_min, a free drum runs out to length_max: a winch_limit fault,
    the rope clamped at its end and the actuated coordinates at rest, frozen."""
    sim = crane(hanging(1.0, 5.0))
    for _ in range(2000):
        sim.step([0.0, 0.0, force])
        if sim.fault is not None:
            break
    assert sim.fault is not None and sim.fault.kind == "winch_limit"
    assert "the rope reached the L end stop" in sim.fault.reason
    assert "winch range 0.3 .. 2 m" in sim.fault.reason
    stopped = sim.state
    assert stopped[LENGTH] == pytest.approx(stop) and np.all(stopped[VEL] == 0.0)
    sim.step([0.0, 0.0, force])
    np.testing.assert_array_equal(sim.state, stopped)


def test_the_trolleys_rails_stop_it_and_the_z_travel_does_not_apply():
    settings = dict(travel_min=(-0.2, -1.0, 5.0), travel_max=(0.2, 1.0, 6.0))  # z: none here
    sim = crane(hanging(1.0), **settings)
    for _ in range(1000):
        sim.step(HOLD + np.array([30.0, 0.0, 0.0]))
        if sim.fault is not None:
            break
    assert sim.fault.kind == "travel_limit"
    assert sim.fault.reason.startswith("the trolley reached the x end stop at 0.2 m (travel")


@pytest.mark.parametrize(
    ("length", "offset", "kind"),
    [
        (0.6, 0.5, None),  # 56°
        (0.55, 0.5, "fall"),  # 65°
        (0.5, 0.5, "domain"),  # horizontal
        (0.0, 0.0, "domain"),  # no rope
        (-0.1, 0.0, "domain"),
    ],
)
def test_faults_use_the_current_rope_length(length, offset, kind):
    x = np.array(hanging(1.0))
    x[LENGTH], x[SWAY] = length, (0.0, offset)
    fault = rope_fault_of(x, 2.5, np.radians(60.0))
    assert (fault and fault.kind) == kind
    if kind == "domain":
        assert "rope length L" in fault.reason and "t = 2.5000 s" in fault.reason


def test_a_fall_is_caught_as_the_rope_shortens_under_a_swing():
    """A 40° swing hauled in hard: the angle grows as L shrinks (the swing's energy
    goes up with the rope's work) until it passes a 45° fault angle."""
    sim = Simulator(
        HoistParams(length_min=0.05),
        SimSettings(initial_state=hanging(1.5, 40.0), actuator=ACTUATOR, fault_angle_deg=45.0),
        DT,
    )
    for _ in range(2000):
        sim.step([0.0, 0.0, -40.0])
        if sim.fault is not None:
            break
    assert sim.fault is not None and sim.fault.kind == "fall", sim.fault
    assert sim.state[LENGTH] < 1.5


def test_a_crane_needs_an_initial_state_and_a_good_one():
    with pytest.raises(ValueError, match="hoisting crane needs an initial_state"):
        Simulator(CRANE, SimSettings(), DT)
    with pytest.raises(ValueError, match=r"initial_state.*\(domain\).*rope length L"):
        crane(hanging(0.0))
    with pytest.raises(ValueError, match="outside the travel"):
        crane(hanging(2.5))  # beyond the winch's length_max


# -- the safe action ---------------------------------------------------------------------------
def test_the_safe_action_stops_the_trolley_and_holds_the_winch():
    """Cut while travelling at 0.5 m/s and paying out at 0.3 m/s with the load swinging: the
    trolley brakes and the winch stops the rope (within the force limits); the load swings on
    below a stopped trolley."""
    x0 = hanging(1.0, 10.0, v_t=(0.5, -0.2), l_dot=0.3)
    sim = crane(x0)
    act = ACTUATOR
    np.testing.assert_allclose(crane(hanging(1.0)).safe_force(), HOLD)
    for _ in range(round(4.0 / DT)):
        force = sim.safe_force()
        assert np.all(force >= act.force_min) and np.all(force <= act.force_max)
        sim.step_safe()
    assert sim.fault is None
    assert np.abs(sim.state[LENGTH_RATE]) < 0.01
    assert np.all(np.abs(sim.state[3:5]) < 0.05)
    assert 1.0 < sim.state[LENGTH] < 1.2  # stopped soon after the cut, not run out


# -- the sensors -------------------------------------------------------------------------------
def test_the_position_channel_reads_the_trolley_and_the_winch():
    x0 = hanging(1.3, 4.0)
    x0 = (0.4, -0.1, *x0[2:])
    sim = crane(x0)
    (position,) = (s for s in sim.measure() if s.channel == "position")
    assert position.values == (0.4, -0.1, 1.3)


def test_the_sway_sensor_measures_angles_of_the_current_rope():
    """A 1° quantum on the rope's projected angles: a 5° tilt reads exactly 5° of whatever
    length the rope has now, so its offset is L·sin 5° (a fixed length would misread it)."""
    sensors = Sensors(sway=Channel(quantum=1.0))
    readings = []
    for length in (0.5, 1.9):
        sim = Simulator(CRANE, SimSettings(initial_state=hanging(length, 5.2)), DT, sensors)
        (sway,) = (s for s in sim.measure() if s.channel == "sway")
        readings.append(sway.values[0])
        assert sway.values[0] == pytest.approx(length * np.sin(np.radians(5.0)), rel=1e-12)
    assert readings[1] > 3 * readings[0]


def test_model_exports_the_ropes_index():
    assert (LENGTH, LENGTH_RATE) == (POS.start + 2, VEL.start + 2)
    assert model.N_STATES == NX


def test_plant_overrides_apply_to_the_cranes_own_parameters():
    assert PlantOverrides(m_s=1.3, g=9.7).apply(CRANE) == HoistParams(m_s=1.3, g=9.7)
    with pytest.raises(SettingsError, match=r"l = 1\.0: is not a parameter of HoistParams"):
        PlantOverrides(l=1.0).apply(CRANE)
