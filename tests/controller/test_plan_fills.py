"""The payload plan is filled whole when it is built (controller/payload_plan.py): no step
on a move's way fills any of its stages, across moves with retargets mid-move, on the three
shipped configurations; and the stages are the flat map of the reference's samples on the
control grid, whatever filled them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from antisway.closed_loop import run_loop
from controller import AntiSwayController
from tests.helpers import config

#: Two targets per configuration (the controller's frame; the crane's load hangs at
#: z = −2 m at the start), alternated every 1.5 s: most retargets come mid-move.
MOVES = {
    "default.yaml": ((0.5, 0.2, 0.0), (0.0, 0.0, 0.0)),
    "hanging.yaml": ((0.5, 0.2, 0.0), (-0.3, 0.1, 0.0)),
    "crane_hoist.yaml": ((1.0, 0.5, -1.0), (0.0, 0.0, -2.0)),
}
RETARGET_S = 1.5


def _counted_run(name: str, duration: float, on_step=None):
    """Run the config's moves; returns the controller and the stages each step filled."""
    cfg = config(name)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    plan = ctl._plan
    fill, step = plan._fill, ctl.step
    in_step, filled = [False], []

    def counted(parts, ref, stages, start, first):
        if in_step[0]:
            filled[-1] += stages.rest
        fill(parts, ref, stages, start, first)

    def counted_step(t, y):
        in_step[0] = True
        filled.append(0)
        try:
            return step(t, y)
        finally:
            in_step[0] = False

    plan._fill, ctl.step = counted, counted_step
    a, b = MOVES[name]
    n = int(duration / RETARGET_S) + 1
    targets = [(RETARGET_S * i, a if i % 2 == 0 else b) for i in range(n)]
    run_loop(cfg, targets, duration, controller=ctl, on_step=on_step)
    return ctl, np.array(filled)


@pytest.mark.parametrize("name", sorted(MOVES))
def test_no_step_fills_a_stage_once_the_moves_are_planned(name):
    _, filled = _counted_run(name, 6.0)
    # the first step plans the first move (a target given before it) and fills it
    assert filled[0] > 0
    assert not filled[1:].any(), np.flatnonzero(filled[1:]) + 1


def test_a_retune_mid_move_refills_the_plan_in_its_own_call():
    """A re-tune (here with the step's own clock: before a step, as a loop applies one)
    builds the new plan whole; the steps after it fill nothing either."""

    def retune(k, ctl):
        if k == 50:  # mid-move
            ctl.retune(ctl.settings)

    _, filled = _counted_run("default.yaml", 3.0, on_step=retune)
    assert not filled[1:].any(), np.flatnonzero(filled[1:]) + 1


@pytest.mark.parametrize("name", sorted(MOVES))
def test_the_stages_are_the_flat_map_of_the_grids_samples(name):
    ctl, _ = _counted_run(name, 2.0)
    plan = ctl._plan
    stages, dt = plan._plan, ctl.settings.dt
    n = stages.rest
    times = stages.start_time + dt * np.arange(n + 1)
    X, U = plan._model.flat_states(ctl.reference.samples_at(times))
    held = plan._model.held_inputs(X, U, dt)
    np.testing.assert_allclose(stages.states[:n], X[:-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(stages.du[:n], held - ctl.qp.u_op, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("name", "payload"),
    # the hoisting crane plans its load's path only
    [(name, True) for name in sorted(MOVES)]
    + [(name, False) for name in sorted(MOVES) if name != "crane_hoist.yaml"],
    ids=lambda value: value if isinstance(value, str) else ("payload", "end-effector")[not value],
)
def test_a_prepared_move_is_adopted_without_sampling_its_path(name, payload):
    """A move planned off the control path (prepare_target, PreparedMove.plan) is filled
    there too: its adoption, mid-move of another, and the steps after it sample nothing
    of its path (the end-effector plan's steps read the clone's grid, handed over)."""
    cfg = config(name)
    settings = cfg.controller
    if not payload:
        settings = replace(settings, plan=replace(settings.plan, payload=False))
    ctl = AntiSwayController(cfg.plant, settings, cfg.sensors)
    sampled = []
    evaluate = ctl.reference._evaluate
    ctl.reference._evaluate = lambda times: sampled.append(len(times)) or evaluate(times)
    a, b = MOVES[name]

    def retarget(k, ctl):
        if k == 40:  # mid-move of the first
            move = ctl.prepare_target(b)
            move.plan()
            sampled.clear()
            ctl.set_prepared_target(move)

    trace = run_loop(cfg, [(0.0, a)], 1.0, controller=ctl, on_step=retarget)
    assert trace.fault is None and len(trace.t) == round(1.0 / settings.dt)
    np.testing.assert_allclose(ctl.reference.target, b)
    assert sampled == [], sampled
