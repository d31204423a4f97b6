"""The step's stats, made when read (controller/mpc.py, AntiSwayController.stats): each
step's own, whenever they are read, with OSQP's numbers of that step's solve."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from antisway.closed_loop import run_loop
from controller import AntiSwayController
from sim import Impulse
from tests.helpers import config


def test_each_steps_stats_are_its_own_whenever_read():
    # a hard push on the sphere mid-move: the force limits bind, so OSQP is called
    cfg = config("default.yaml")
    cfg = replace(cfg, sim=replace(cfg.sim, impulses=(Impulse(0.5, (0.15, 0.0, 0.0)),)))
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    assert ctl.stats is None
    seen = []

    def after_step(k, t, c):
        stats = c.stats
        assert stats is c.stats  # made once per step
        assert stats.t == t
        assert stats.delay_steps == c.delay_steps
        np.testing.assert_array_equal(stats.disturbance, c.estimator.disturbance)
        if seen:
            earlier, its_t = seen[-1]
            assert earlier.t == its_t and earlier is not stats  # the last step's, kept
        seen.append((stats, t))

    trace = run_loop(cfg, (0.5, 0.0, 0.0), 1.5, controller=ctl, after_step=after_step)
    stats = [s for s, _ in seen]
    np.testing.assert_array_equal([s.u for s in stats], trace.u)  # the forces returned
    solved = [s for s in stats if s.iterations > 0]
    assert solved, "the move never bound: no solve to check"
    assert all(s.status == "solved" and s.solve_time_us > 0 for s in solved if s.law == "mpc")
    assert all(
        s.iterations == 0 and s.solve_time_us == 0.0
        for s in stats
        if s.status == "solved" and s not in solved
    )
    assert stats[-1].reference_done and not stats[0].reference_done


def test_stats_read_only_at_the_end_are_the_last_steps():
    cfg = config("default.yaml")
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    trace = run_loop(cfg, (0.2, 0.0, 0.0), 0.5, controller=ctl)
    assert ctl.stats.t == trace.t[-1]
    assert ctl.stats.u == tuple(trace.u[-1])
