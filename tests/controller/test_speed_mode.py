"""Drives in speed mode (issue 19, item 4): the MPC's model includes the drive's speed loop,
and the plan's setpoints bring the axes' speeds where the plan has them.

* the speed-mode model's linearisation equals the simulator's own drive's (sim/speed_drive.py
  derives it another way: through the drive's force and the force dynamics), for the
  inverted pole, the hanging crane and the hoisting crane;
* the held setpoints, played through an exact first-order speed loop, give the plan's
  speeds at every period's end;
* the plain library loop with the simulator in speed mode brings both fixed
  configurations' loads in still.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antisway.config import load_config
from controller import AntiSwayController
from controller.plant_models import HoistModel, PoleModel
from controller.settings import DriveSettings
from model import VEL, PlantParams, sway_deg
from model.hoist import HoistParams
from model.kinds import kind_of
from sim import Simulator
from sim.settings import ActuatorSettings
from sim.speed_drive import drive_vector, speed_jacobians

SPEED = DriveSettings("speed", time_constant_s=0.025)
WIDE = ActuatorSettings(
    mode="speed",
    speed_time_constant_s=SPEED.time_constant_s,
    max_accel=(1e3, 1e3, 1e3),
    force_min=(-1e6, -1e6, -1e6),
    force_max=(1e6, 1e6, 1e6),
)


@pytest.mark.parametrize(
    "model",
    [
        PoleModel(PlantParams(configuration="inverted"), SPEED),
        PoleModel(PlantParams(configuration="hanging", m_e=10.0, m_s=5.0, l=1.0), SPEED),
        HoistModel(HoistParams(length_max=3.0), 1.7, SPEED),
    ],
    ids=["inverted", "hanging", "hoist"],
)
def test_the_speed_mode_model_is_the_simulated_drive_linearised(model):
    linear = model.linear
    x = model.rest_state(np.zeros(3))
    x[2] = getattr(model, "length", 0.0)
    A, B = (
        np.array(m)
        for m in speed_jacobians(kind_of(model.params))(
            x, np.zeros(3), np.zeros(3), model.params.as_vector(), drive_vector(WIDE)
        )
    )
    np.testing.assert_allclose(linear.A, A, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(linear.B, B, atol=1e-9 * np.abs(B).max())
    np.testing.assert_array_equal(linear.u_op, np.zeros(3))


@settings(max_examples=30, deadline=None)
@given(
    speeds=st.lists(
        st.tuples(*[st.floats(-2.0, 2.0, allow_nan=False)] * 3), min_size=2, max_size=30
    ),
    dt=st.sampled_from([0.005, 0.02]),
)
def test_held_setpoints_through_the_speed_loop_give_the_plans_speeds(speeds, dt):
    X = np.zeros((len(speeds), 10))
    X[:, VEL] = speeds
    model = PoleModel(PlantParams(), SPEED)
    held = model.held_inputs(X, None, dt)
    v = X[0, VEL].copy()
    beta = np.exp(-dt / SPEED.time_constant_s)
    for k, setpoint in enumerate(held):
        v = setpoint + (v - setpoint) * beta  # the loop's exact response over a period
        np.testing.assert_allclose(v, X[k + 1, VEL], atol=1e-9)


@pytest.mark.parametrize(
    ("name", "target"),
    [("config/hanging.yaml", (0.8, 0.3, 0.0)), ("config/default.yaml", (0.5, 0.0, 0.0))],
    ids=["crane", "inverted"],
)
def test_both_configurations_bring_the_load_in_still_with_speed_mode_drives(name, target):
    cfg = load_config(name)
    limits = replace(cfg.controller.limits, force_min=(-2.0, -2.0, -1.0), force_max=(2.0, 2.0, 1.0))
    controller = replace(cfg.controller, drive=DriveSettings("speed"), limits=limits)
    actuator = replace(cfg.sim.actuator, mode="speed", lag_s=0.0)
    sim = Simulator(cfg.truth, replace(cfg.sim, actuator=actuator), controller.dt)
    ctl = AntiSwayController(cfg.plant, controller)
    ctl.set_target(target)
    settled_at, residual = None, 0.0
    for _ in range(round(8.0 / controller.dt)):
        u = ctl.step(sim.t, sim.state)
        assert np.all(np.abs(u) <= np.abs(limits.force_max) + 1e-9)  # setpoints, m/s
        sim.step(u)
        assert sim.fault is None, sim.fault.reason
        x = sim.state
        sway = float(sway_deg(x, cfg.truth.l))
        still = np.linalg.norm(x[:3] - target) < 0.01 and sway < 0.1
        settled_at = (settled_at or sim.t) if still else None
        if sim.t > ctl.reference.end_time() + 0.5:
            residual = max(residual, sway)
    assert settled_at is not None and settled_at <= 1.2 * ctl.reference.end_time()
    assert residual <= 0.1


@pytest.mark.parametrize(
    ("name", "target"),
    [("config/hanging.yaml", (0.5, 0.2, 0.0)), ("config/default.yaml", (0.5, 0.0, 0.0))],
    ids=["crane", "inverted"],
)
def test_an_untold_delay_of_speed_setpoints_is_measured_and_the_load_arrives_still(name, target):
    """Two periods of actuator delay nobody told the controller, drives in speed mode: the
    delay is measured mid-move and the load still arrives still. Every setpoint stays
    within the speed loop's reach of the estimated speeds (a_max·τ): beyond it the drive
    accelerates no more, and a setpoint asking more once left the crane swinging 5° and
    the pole falling after the delay's switch."""
    cfg = load_config(name)
    limits = replace(cfg.controller.limits, force_min=(-1.5, -1.5, -1.0), force_max=(1.5, 1.5, 1.0))
    drive = DriveSettings("speed")
    controller = replace(cfg.controller, drive=drive, limits=limits)
    delay = 2 * controller.dt
    actuator = replace(cfg.sim.actuator, mode="speed", lag_s=0.0, delay_s=delay)
    sim = Simulator(cfg.truth, replace(cfg.sim, actuator=actuator), controller.dt)
    ctl = AntiSwayController(cfg.plant, controller)
    ctl.set_target(target)
    reach = np.asarray(drive.max_accel) * drive.time_constant_s
    beta = np.exp(-controller.dt / drive.time_constant_s)  # the loop's lag over a period
    residual = 0.0
    for _ in range(round(6.0 / controller.dt)):
        u = ctl.step(sim.t, sim.state)
        rate = ctl.estimate[VEL]
        for v_sp in [u, *ctl.forces_ahead(10)]:  # and the ones a late command's period plays
            lead = np.abs(v_sp - rate)
            at_limit = np.isclose(np.abs(v_sp), np.asarray(limits.force_max))
            assert np.all((lead <= reach + 1e-9) | at_limit), (sim.t, v_sp, rate)
            rate = beta * rate + (1 - beta) * v_sp
        sim.step(u)
        assert sim.fault is None, sim.fault.reason
        if sim.t > ctl.reference.end_time() + 0.5:
            residual = max(residual, float(sway_deg(sim.state, cfg.truth.l)))
    assert ctl.delay_steps == 2
    assert residual <= 0.1
    assert np.linalg.norm(sim.state[:3] - target) < 0.01
