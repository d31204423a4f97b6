"""The hoisting crane under the MPC about its load's plan (issue 19, item 3), in the plain
library loop a user writes: ``AntiSwayController(HoistParams(...), settings)`` and the
simulator of the nonlinear crane (sim.Simulator with a HoistParams truth), perfect
sensors, the truth's load mass ±30 % off the model's. Judged on the simulated truth:
the load settled (1 cm, 0.1°) within 1.2× the load's plain Ruckig move, the rope taut
(no slack_rope fault) and the forces within their limits all along.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from ruckig import InputParameter, Ruckig, Trajectory

from controller import AntiSwayController, TargetError
from controller.plant_models import SCHEDULE_RATIO, HoistModel
from controller.settings import (
    ControllerSettings,
    DriveSettings,
    Limits,
    ReferenceLimits,
    Weights,
)
from model.hoist import HoistParams
from model.sensors import Sensors
from sim import Simulator
from sim.settings import ActuatorSettings, SimSettings

DT = 0.02
CRANE = HoistParams(m_t=10.0, m_w=1.0, m_s=1.0, length_min=0.5, length_max=3.0)
SETTINGS = ControllerSettings(
    dt=DT,
    horizon=40,
    weights=Weights(
        position=(300.0, 300.0, 300.0), sway=1000.0, sway_rate=100.0, force=1e-3, force_rate=1e-2
    ),
    limits=Limits(
        force_min=(-60.0, -60.0, -40.0),
        force_max=(60.0, 60.0, 20.0),
        sway_deg=10.0,
        workspace_min=(-2.0, -2.0, -3.0),
        workspace_max=(2.0, 2.0, -0.5),
        velocity_max=(1.5, 1.5, 1.0),
    ),
    reference=ReferenceLimits(
        velocity=(0.5, 0.5, 0.4), acceleration=(0.5, 0.5, 0.5), jerk=(2.0, 2.0, 2.0)
    ),
)


def _plain_duration(start, target) -> float:
    """The load's plain Ruckig move from rest at ``start`` to rest at ``target``, s."""
    inp = InputParameter(3)
    inp.current_position, inp.target_position = list(start), list(target)
    lim = SETTINGS.reference
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (
        list(lim.velocity),
        list(lim.acceleration),
        list(lim.jerk),
    )
    trajectory = Trajectory(3)
    Ruckig(3).calculate(inp, trajectory)
    return trajectory.duration


def _run(rope: float, target, mass_factor: float, seconds: float, settings=SETTINGS, sensors=None):
    """The loop from the load at rest under the trolley at the origin on ``rope`` m, the
    sim's drives in ``settings.drive``'s mode, its ``sensors`` (default: perfect) the
    controller's too; returns (settle time s or None, the
    controller, the rope lengths seen)."""
    truth = replace(CRANE, m_s=CRANE.m_s * mass_factor)
    start = np.zeros(10)
    start[2] = rope
    drives = ActuatorSettings(
        mode=settings.drive.mode, force_min=(-80.0, -80.0, -40.0), force_max=(80, 80, 40)
    )
    sim = Simulator(truth, SimSettings(initial_state=tuple(start), actuator=drives), DT, sensors)
    ctl = AntiSwayController(CRANE, settings, sensors)
    target = np.asarray(target, dtype=float)
    ctl.set_target(target)
    settled_at, ropes = None, []
    for _ in range(round(seconds / DT)):
        u = ctl.step(sim.t, sim.measure())
        sim.step(u)
        assert sim.fault is None, sim.fault.reason
        x = sim.state
        ropes.append(x[2])
        load = np.array([x[0] + x[6], x[1] + x[7], -np.sqrt(x[2] ** 2 - x[6] ** 2 - x[7] ** 2)])
        sway = np.degrees(np.arcsin(np.hypot(x[6], x[7]) / x[2]))
        still = np.linalg.norm(load - target) < 0.01 and sway < 0.1
        settled_at = (settled_at or sim.t) if still else None
        u_lo, u_hi = np.asarray(settings.limits.force_min), np.asarray(settings.limits.force_max)
        assert np.all(u >= u_lo - 1e-9) and np.all(u <= u_hi + 1e-9)
    return settled_at, ctl, np.array(ropes)


@pytest.mark.parametrize("mass_factor", [0.7, 1.3])
@pytest.mark.parametrize(
    ("rope", "target"),
    [
        (2.0, (1.5, 0.0, -0.8)),  # lift while travelling: 2 m of rope to 0.8 m
        (0.8, (1.2, 0.4, -2.0)),  # lower while travelling, in x and y
    ],
    ids=["lift", "lower"],
)
def test_a_hoist_and_travel_move_arrives_still_within_its_plain_ruckig_time(
    rope, target, mass_factor
):
    plain = _plain_duration((0.0, 0.0, -rope), target)
    settled_at, _, ropes = _run(rope, target, mass_factor, plain + 5.0)
    assert settled_at is not None, "never settled within 1 cm and 0.1°"
    assert settled_at <= 1.2 * plain, f"settled at {settled_at:.2f} s, {settled_at / plain:.2f}×"
    assert max(ropes) / min(ropes) >= 2.0  # the rope length changed ≥ 2×, as the issue asks


def test_the_linearisation_follows_the_rope_through_a_sixfold_lift():
    """0.5 m → 2.9 m of rope: the sway's period grows 2.4×; the model is rescheduled on
    the grid of SCHEDULE_RATIO along the way, and the load arrives still (one
    linearisation at the start's length left 0.17° of sway swinging, measured)."""
    plain = _plain_duration((0.0, 0.0, -0.5), (1.5, 0.5, -2.9))
    settled_at, ctl, _ = _run(0.5, (1.5, 0.5, -2.9), 1.0, plain + 5.0)
    assert isinstance(ctl.model, HoistModel)
    assert abs(np.log(ctl.model.length / 2.9)) <= np.log(SCHEDULE_RATIO)
    assert settled_at is not None and settled_at <= 1.2 * plain


def test_a_target_whose_rope_the_winch_cannot_reach_is_refused_naming_the_range():
    """A load target inside the workspace's box whose rope at rest is shorter than the
    winch reaches."""
    relaxed = replace(SETTINGS, limits=replace(SETTINGS.limits, workspace_max=(2.0, 2.0, -0.1)))
    ctl = AntiSwayController(CRANE, relaxed)
    range_ = r"L = −z = 0.3 m, outside the winch's range \[0.5, 3\] m"
    with pytest.raises(TargetError, match=range_):
        ctl.set_target((0.5, 0.0, -0.3))


def test_the_end_effector_plan_is_refused_for_the_crane():
    settings = replace(SETTINGS, plan=replace(SETTINGS.plan, payload=False))
    with pytest.raises(ValueError, match=r"plan\.payload"):
        AntiSwayController(CRANE, settings)


@pytest.mark.parametrize("mass_factor", [0.7, 1.3])
def test_the_crane_with_speed_mode_drives_lifts_while_travelling(mass_factor):
    """Drives in speed mode: the command is the trolley's and the rope's speed setpoints
    (bounded by the limits' force_min/max, m/s), the sim's drives follow them through
    their own speed loop; the MPC's model includes that loop."""
    limits = replace(SETTINGS.limits, force_min=(-1.5, -1.5, -1.0), force_max=(1.5, 1.5, 1.0))
    speed = replace(SETTINGS, drive=DriveSettings("speed"), limits=limits)
    plain = _plain_duration((0.0, 0.0, -2.0), (1.5, 0.0, -0.8))
    settled_at, _, ropes = _run(2.0, (1.5, 0.0, -0.8), mass_factor, plain + 5.0, speed)
    assert settled_at is not None and settled_at <= 1.2 * plain
    assert max(ropes) / min(ropes) >= 2.0


@pytest.mark.parametrize("mass_factor", [0.7, 1.3])
def test_the_crane_camera_lifts_while_travelling_within_the_bar(mass_factor):
    """The crane camera (model.sensors' crane_camera: the sway at 25 Hz, 40 ms late, 0.1°
    of noise, no rate; the trolley's and the winch's encoders): the Kalman filter's model
    switches with the rope's linearisation, and the load still arrives within 1.2× and
    0.1° (measured: 1.08×, 0.03° left)."""
    plain = _plain_duration((0.0, 0.0, -2.0), (1.5, 0.0, -0.8))
    camera = Sensors(preset="crane_camera")
    settled_at, _, _ = _run(2.0, (1.5, 0.0, -0.8), mass_factor, plain + 5.0, sensors=camera)
    assert settled_at is not None and settled_at <= 1.2 * plain


def test_the_winch_never_pays_out_harder_than_the_taut_rope_allows():
    """The rope only pulls: the MPC holds the tension floor (0.2 m_s g) as a bound on
    the winch's force, F_w ≤ m_w g − floor·(m_w + m_s)/m_s (the tension linearised at
    rest). A load found 30 cm above its plan, at rest, makes the feedback pay out: the
    winch's command stops at the bound (without it the force limit, 20 N, would slacken
    the rope: the sim's slack_rope fault) and the load goes down taut."""
    floor = 0.2 * CRANE.m_s * CRANE.g
    bound = CRANE.m_w * CRANE.g - floor * (CRANE.m_w + CRANE.m_s) / CRANE.m_s
    ctl = AntiSwayController(CRANE, SETTINGS)
    assert ctl.qp.force_max[2] == pytest.approx(bound) and bound < SETTINGS.limits.force_max[2]
    at_rest = np.zeros(10)
    at_rest[2] = 2.0
    ctl.step(0.0, at_rest)  # the plan: rest at 2 m of rope
    start = at_rest.copy()
    start[2] = 1.7
    sim = Simulator(CRANE, SimSettings(initial_state=tuple(start)), DT)
    winch = []
    for _ in range(100):
        u = ctl.step(sim.t + DT, sim.state)
        winch.append(u[2])
        sim.step(u)
        assert sim.fault is None, sim.fault.reason
    assert max(winch) == pytest.approx(bound)  # it bound
    assert abs(sim.state[2] - 2.0) < 0.01
