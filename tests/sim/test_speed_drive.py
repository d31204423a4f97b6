"""Drives in speed mode (ActuatorSettings.mode = "speed", sim/speed_drive.py, sim/drives.py):
the first-order speed loop whatever the load does, its acceleration and force limits, the
delay on setpoints, the safe action, slack rope, and the compiled step equal to CasADi's."""

from __future__ import annotations

import numpy as np
import pytest

from model import NU, NX, POS, SWAY, SWAY_RATE, VEL, PlantParams, SettingsError
from model.hoist import LENGTH, LENGTH_RATE, HoistParams
from model.kinds import KINDS, derived
from sim import ActuatorSettings, SimSettings, Simulator
from sim.integrator import casadi_step, compiled_step, find_compiler
from sim.speed_drive import N_DRIVE, drive_force, drive_vector

DT = 0.005
TAU = ActuatorSettings().speed_time_constant_s
LIMITS = dict(force_min=(-60.0, -60.0, -60.0), force_max=(60.0, 60.0, 80.0))
CRANE = HoistParams()
PLANTS = {
    "inverted": PlantParams(),
    "hanging": PlantParams(configuration="hanging"),
    "hoist": CRANE,
}


def speed(**changes) -> ActuatorSettings:
    return ActuatorSettings(mode="speed", **{**LIMITS, **changes})


def start(kind: str, tilt_deg: float = 0.0) -> tuple[float, ...]:
    """At rest at the origin (the crane on 1.2 m of rope), tilted ``tilt_deg`` towards +x."""
    x = np.zeros(NX)
    length = 1.2 if kind == "hoist" else PLANTS[kind].l
    if kind == "hoist":
        x[LENGTH] = length
    x[SWAY] = length * np.sin(np.radians(tilt_deg)), 0.0
    return tuple(x)


def sim_of(kind: str, actuator: ActuatorSettings, tilt_deg: float = 0.0, **settings) -> Simulator:
    x0 = settings.pop("initial_state", start(kind, tilt_deg))
    return Simulator(PLANTS[kind], SimSettings(actuator=actuator, initial_state=x0, **settings), DT)


# -- the step ----------------------------------------------------------------------------------
def random_inputs(rng: np.random.Generator, kind: str):
    """A state up to 40° off vertical and moving, setpoints up to 2 m/s, limits that bind
    now and then (accelerations of 2–30 m/s², forces of 20–80 N)."""
    p = PLANTS[kind]
    length = rng.uniform(0.5, 2.0) if kind == "hoist" else p.l
    x = np.zeros(NX)
    x[POS] = rng.uniform(-1, 1, 3)
    if kind == "hoist":
        x[LENGTH] = length
    x[VEL] = rng.uniform(-1, 1, 3)
    angle, direction = rng.uniform(0, np.radians(40)), rng.uniform(0, 2 * np.pi)
    x[SWAY] = length * np.sin(angle) * np.array([np.cos(direction), np.sin(direction)])
    x[SWAY_RATE] = rng.uniform(-1, 1, 2)
    z = np.concatenate([x, np.zeros(NU)])
    actuator = ActuatorSettings(
        mode="speed",
        speed_time_constant_s=rng.uniform(0.01, 0.05),
        max_accel=tuple(rng.uniform(2, 30, 3)),
        force_min=tuple(-rng.uniform(20, 80, 3)),
        force_max=tuple(rng.uniform(20, 80, 3)),
    )
    d = drive_vector(actuator)
    assert d.shape == (N_DRIVE,)
    v_sp, w, f_s = rng.uniform(-2, 2, 3), rng.normal(0, 1, 3), rng.uniform(-2, 2, 3)
    return z, v_sp, w, f_s, np.array(p.as_vector()), d, np.array([DT])


@pytest.mark.parametrize("kind", KINDS)
def test_the_compiled_speed_step_gives_the_bits_of_casadis(kind, tmp_path):
    compiler = find_compiler()
    if compiler is None:
        pytest.skip("no C compiler on this machine: only the CasADi form runs")
    compiled = compiled_step(kind, 10, tuple(compiler), tmp_path, "speed")
    reference = casadi_step(kind, 10, "speed")
    assert compiled.name() == reference.name() == f"sim_speed_step_{kind}_10"
    rng = np.random.default_rng(40 + KINDS.index(kind))
    for _ in range(200):
        args = random_inputs(rng, kind)
        for a, b in zip(compiled(*args), reference(*args), strict=True):
            assert np.all(np.isfinite(np.array(a)))
            np.testing.assert_array_equal(np.array(a), np.array(b))


@pytest.mark.parametrize("kind", KINDS)
def test_the_drives_force_gives_the_speed_loops_acceleration_through_the_force_dynamics(kind):
    """Within the force limits, the force the drive reports, fed to the plant's force
    dynamics, accelerates the axes at clip((v_sp − v)/τ, ±a_max) exactly (to rounding)."""
    rng = np.random.default_rng(50 + KINDS.index(kind))
    dynamics = derived(kind).dynamics
    for _ in range(200):
        z, v_sp, w, f_s, p, d, _ = random_inputs(rng, kind)
        d[4:] = np.repeat([-1e4, 1e4], 3)  # force limits out of reach
        x = z[:NX]
        u = np.array(drive_force(kind)(x, v_sp, w, f_s, p, d)).reshape(-1)
        xdot = np.array(dynamics(x, u - w, f_s, p)).reshape(-1)
        expected = np.clip((v_sp - x[VEL]) / d[0], -d[1:4], d[1:4])
        np.testing.assert_allclose(xdot[VEL], expected, rtol=1e-10, atol=1e-10)


# -- the speed loop ----------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["hanging", "hoist"])
def test_the_axes_follow_a_first_order_lag_whatever_the_load_does(kind):
    """Setpoints stepped on all three axes, acceleration limits out of reach: each speed is
    v_sp (1 − exp(−t/τ)) while the load swings behind the carriage (the crane's rope paying
    out too)."""
    setpoint = np.array([0.2, -0.1, 0.15])
    unlimited = dict(force_min=(-500.0,) * 3, force_max=(500.0,) * 3)
    sim = sim_of(kind, speed(max_accel=(50.0, 50.0, 50.0), **unlimited))
    for k in range(1, 61):
        sim.step(setpoint)
        expected = setpoint * (1 - np.exp(-k * DT / TAU))
        np.testing.assert_allclose(sim.state[VEL], expected, rtol=0, atol=1e-8)
    assert sim.fault is None and np.abs(sim.state[SWAY_RATE]).max() > 0.05


def test_the_acceleration_limit_ramps_the_speed():
    sim = sim_of("hanging", speed())  # max_accel 5 m/s² by default
    for _ in range(20):
        sim.step([1.0, 0.0, 0.0])
    assert sim.state[3] == pytest.approx(5.0 * 20 * DT, rel=1e-9)


def test_at_the_force_limit_the_axis_accelerates_as_the_force_lets_it():
    """A 2 N limit on x: the drive saturates, the axis lags far behind the loop's lag (at
    most F/m_e, the carriage alone, as the load swings back at first)."""
    sim = sim_of("hanging", speed(force_max=(2.0, 60.0, 80.0)))
    for _ in range(40):
        sim.step([0.5, 0.0, 0.0])
    assert sim.applied_force[0] == pytest.approx(2.0, rel=1e-12)
    assert sim.state[3] <= 2.0 / PLANTS["hanging"].m_e * 40 * DT  # not 0.5 m/s


@pytest.mark.parametrize("kind", KINDS)
def test_at_rest_the_drive_holds_the_weight(kind):
    """Zero setpoints at rest: the drive's force is the one that holds the plant."""
    sim = sim_of(kind, speed())
    weight = (
        [0.0, 0.0, -CRANE.m_s * CRANE.g]
        if kind == "hoist"
        else [0.0, 0.0, PLANTS[kind].total_mass * PLANTS[kind].g]
    )
    np.testing.assert_allclose(sim.applied_force, weight, atol=1e-12)
    for _ in range(100):
        sim.step([0.0, 0.0, 0.0])
    np.testing.assert_allclose(sim.applied_force, weight, atol=1e-9)
    np.testing.assert_allclose(sim.state, start(kind), atol=1e-12)


def test_the_delay_holds_back_setpoints_like_forces():
    """4 steps of delay: the run is the undelayed one 4 steps late (the line starts with the
    safe command, zero, which keeps the rest)."""
    plain = sim_of("hoist", speed())
    late = sim_of("hoist", speed(delay_s=4 * DT))
    commands = [np.array([0.3 * np.sin(k / 7), 0.1, -0.2 * np.cos(k / 5)]) for k in range(80)]
    plain_states = []
    for u in commands:
        plain.step(u)
        plain_states.append(plain.state)
    for k, u in enumerate(commands):
        late.step(u)
        if k >= 4:
            np.testing.assert_allclose(late.state, plain_states[k - 4], rtol=0, atol=1e-12)


# -- the crane's rope --------------------------------------------------------------------------
def test_a_winch_faster_than_free_fall_slackens_the_rope_and_the_default_limit_prevents_it():
    """Paying out at 2 m/s from rest: with a 20 m/s² limit the winch accelerates the rope
    faster than g, the rope goes slack; with the default 5 m/s² it stays taut."""
    hard = sim_of("hoist", speed(max_accel=(5.0, 5.0, 20.0)))
    hard.step([0.0, 0.0, 2.0])
    assert hard.fault is not None and hard.fault.kind == "slack_rope"
    gentle = sim_of("hoist", speed())
    for _ in range(60):
        gentle.step([0.0, 0.0, 2.0])
    assert gentle.fault is None and gentle.state[LENGTH_RATE] > 1.4


# -- the safe action ---------------------------------------------------------------------------
def test_the_safe_action_stops_the_crane_in_speed_mode():
    x0 = np.array(start("hoist", 10.0))
    x0[VEL] = 0.5, -0.2, 0.3
    sim = sim_of("hoist", speed(), initial_state=tuple(x0))
    np.testing.assert_array_equal(sim.safe_force(), 0.0)  # setpoints: stop
    for _ in range(round(1.0 / DT)):
        sim.step_safe()
    assert sim.fault is None
    np.testing.assert_allclose(sim.state[VEL], 0.0, atol=1e-9)  # 0.5 m/s at 5 m/s²: 0.1 s
    assert np.abs(sim.state[SWAY_RATE]).max() > 0.05  # the load swings on


def test_the_inverted_pole_is_held_upright_in_speed_mode():
    """The hold's LQR on the plant driven in speed mode, from 4°: it never tips further, and
    settles within 3 s."""
    sim = sim_of("inverted", speed(), tilt_deg=4.0)
    tilt = []
    for _ in range(round(3.0 / DT)):
        sim.step_safe()
        tilt.append(np.degrees(np.arcsin(np.hypot(*sim.state[SWAY]) / PLANTS["inverted"].l)))
    assert sim.fault is None
    assert max(tilt) <= 4.0 + 1e-9 and tilt[-1] < 0.1
    assert np.abs(sim.state[POS]).max() < 0.35


# -- settings ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "changes"),
    [
        ("mode", {"mode": "torque"}),
        ("speed_time_constant_s", {"speed_time_constant_s": 0.0}),
        ("max_accel", {"max_accel": (5.0, 0.0, 5.0)}),
        ("lag_s", {"mode": "speed", "lag_s": 0.01}),
    ],
)
def test_bad_drive_settings_are_refused_naming_the_field(field, changes):
    with pytest.raises(SettingsError) as caught:
        ActuatorSettings(**changes)
    assert caught.value.field == field


def test_force_mode_is_the_default_and_a_bad_setpoint_is_named():
    assert ActuatorSettings().mode == "force"
    sim = sim_of("hoist", speed())
    with pytest.raises(ValueError, match="speed setpoint command u has a non-finite entry"):
        sim.step([np.nan, 0.0, 0.0])
