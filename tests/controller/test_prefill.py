"""The plan's chunks filled after the command is sent (``prefill``) instead of in the
step that reaches them: the same forces, and no step fills a chunk itself."""

from __future__ import annotations

import numpy as np

from controller import AntiSwayController
from sim import Simulator
from tests.helpers import config


def _move(prefill: bool):
    cfg = config("default.yaml")
    sim = Simulator(cfg.plant, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    fills_in_step = []
    fill = ctl._plan._fill
    in_step = [False]

    def counted(plan, end):
        if in_step[0]:
            fills_in_step.append(end)
        fill(plan, end)

    ctl._plan._fill = counted
    ctl.set_target([0.5, 0.2, 0.0])
    forces = []
    for k in range(500):  # 2.5 s: the move (1.3 s) and its rest
        if k == 250:
            ctl.set_target([0.0, 0.0, 0.0])  # a retarget plans anew mid-run
        in_step[0] = True
        u = ctl.step(sim.t, sim.measure())
        in_step[0] = False
        if prefill:
            ctl.prefill()
        forces.append(u)
        sim.step(u)
    return np.array(forces), fills_in_step


def test_prefilled_chunks_give_the_same_forces_and_no_step_fills_one():
    plain, fills_plain = _move(prefill=False)
    prefilled, fills = _move(prefill=True)
    assert len(fills_plain) >= 3  # without it the steps fill their chunks
    np.testing.assert_array_equal(prefilled, plain)
    # only the first step of each move fills (its plan is new): none of the chunks after
    assert len(fills) <= 2, fills
