"""The hoisting crane's schedule of linearisations (controller.schedule.Schedule, issue 19's
step time at p99): a planned move builds the QP and the filter of every rope length its
path passes through, so the steps that switch between them build nothing, refill none of
the plan's stages, and leave the plan the step followed in place.

The settings here are this file's own (a sway weight no other test uses), so the process'
caches (controller.qp.condensed_qp, controller.estimator._filter_model) hold none of
their QPs before a test plans its move.
"""

from __future__ import annotations

import math
import threading
from dataclasses import replace

import numpy as np

from controller import AntiSwayController
from controller.estimator import _filter_model
from controller.plant_models import HoistModel
from controller.qp import condensed_qp
from sim import Simulator
from sim.settings import ActuatorSettings, SimSettings
from tests.controller.test_hoist_closed_loop import CRANE, DT, SETTINGS

#: A lift while travelling: 2 m of rope to 0.8 m (five grid points of the schedule).
START_ROPE = 2.0
TARGET = (1.5, 0.0, -0.8)


def _settings(sway_weight: float):
    """SETTINGS with a sway weight of its own: QPs no other test has built."""
    return replace(SETTINGS, weights=replace(SETTINGS.weights, sway=sway_weight))


def _at_rest(settings) -> tuple[AntiSwayController, Simulator]:
    """A controller and the simulated crane, the load at rest on START_ROPE m of rope,
    after the controller's first step (which takes the rope's length up from the model's
    default, the winch's longest)."""
    start = np.zeros(10)
    start[2] = START_ROPE
    drives = ActuatorSettings(force_min=(-80.0, -80.0, -40.0), force_max=(80.0, 80.0, 40.0))
    sim = Simulator(CRANE, SimSettings(initial_state=tuple(start), actuator=drives), DT)
    ctl = AntiSwayController(CRANE, settings)
    sim.step(ctl.step(sim.t, sim.state))
    return ctl, sim


def _misses() -> tuple[int, int]:
    """The QP and filter caches' misses so far."""
    return condensed_qp.cache_info().misses, _filter_model.cache_info().misses


def _follow(ctl: AntiSwayController, sim: Simulator, on_step=None) -> list[float]:
    """Step until the move's end and a second more; returns the model's rope length
    after each step. ``on_step(ctl, switched)`` is called after each."""
    lengths = []
    steps = math.ceil((ctl.reference.end_time() - sim.t + 1.0) / DT)
    for _ in range(steps):
        before = ctl.model
        sim.step(ctl.step(sim.t, sim.state))
        lengths.append(ctl.model.length)
        if on_step is not None:
            on_step(ctl, ctl.model is not before)
    return lengths


def test_a_planned_hoisting_move_builds_no_qp_in_its_steps():
    ctl, sim = _at_rest(_settings(1001.0))
    before = _misses()
    ctl.set_target(TARGET)
    planned = _misses()
    assert planned[0] - before[0] >= 4, "set_target built the QPs along the path"
    assert planned[1] - before[1] >= 4, "… and their filters"
    lengths = _follow(ctl, sim)
    assert _misses() == planned, "a step built a QP or a filter"
    assert len(set(lengths)) >= 4, "the model switched along the lift"
    assert abs(ctl.model.length - 0.8) / 0.8 < 0.15


def test_a_move_planned_off_the_control_path_builds_them_on_the_planners_thread():
    ctl, sim = _at_rest(_settings(1002.0))
    move = ctl.prepare_target(TARGET)
    before = _misses()
    planner = threading.Thread(target=move.plan)
    planner.start()
    planner.join()
    planned = _misses()
    assert planned[0] - before[0] >= 4
    assert ctl.set_prepared_target(move) == move.duration
    lengths = _follow(ctl, sim)
    assert _misses() == planned
    assert len(set(lengths)) >= 4


def test_a_switch_refills_no_stage_and_keeps_the_window_the_step_read():
    """The plan is filled whole when the move is planned, as a fixed rope's, and no switch
    fills a stage again; right after each switching step the plan its step read
    (ctl.plan(), from the estimate on) and the forces ahead are still that step's."""
    ctl, sim = _at_rest(_settings(1003.0))
    ctl.set_target(TARGET)
    fills = []
    fill = ctl._plan._fill
    ctl._plan._fill = lambda plan: (fills.append(plan.rest), fill(plan))[1]
    switches = []

    def check(c: AntiSwayController, switched: bool) -> None:
        if switched:
            switches.append(c.model.length)
            assert np.allclose(c.plan()[0], c.estimate, atol=1e-9)
            assert np.isfinite(c.forces_ahead(5)).all()

    _follow(ctl, sim, check)
    assert len(switches) >= 3
    assert fills == []


def test_the_linearisations_along_a_path_span_its_rope_and_hold_the_schedules_choice():
    """HoistModel.linearisations: the grid points nearest every rope length of the path
    (its depth, and at the sway limit's angle), which rescheduled() picks among."""
    ctl, _ = _at_rest(SETTINGS)
    ctl.set_target(TARGET)
    models = ctl.model.linearisations(ctl.reference, SETTINGS)
    lengths = [m.length for m in models]
    assert lengths == sorted(lengths) and min(lengths) <= 0.8 and max(lengths) >= 2.0 / 1.25
    for rope in np.linspace(0.8, 2.0, 25):
        x = np.zeros(10)
        x[2] = rope
        chosen = HoistModel(CRANE, 3.0).rescheduled(x)
        assert chosen in models, f"{rope:.3f} m of rope switches to {chosen.length:.3f} m"
