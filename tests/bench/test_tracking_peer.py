"""The benchmark's plain-QP peer: TinyMPC on the 10-state tracking MPC (bench/peers.py
TrackingProblem), with the real solver and the real nonlinear plant.

* The problem carries the controller's weights and limits.
* TinyMPC, given Q − ρI and R − ρI (R − ρI is negative here: R = 0.01 < ρ), solves
  exactly the QP that the sparse OSQP peer poses with TinyMPC's terminal cost, with
  the force box partly active.
* In the bench's closed loop on a short move, every force and every planned input is
  within its box, the plan's sway within its box, and the pole arrives. A few steps
  reach TinyMPC's iteration cap: those where the plan's sway reaches its box (ADMM
  with one small ρ converges slowly on an active state box; OSQP solves them).
"""

from __future__ import annotations

import numpy as np
import pytest

from antisway.closed_loop import run_loop, tilted_state
from antisway.config import load_config
from bench import run as bench_run
from bench.peers import SparseOSQPPeer, TinyMPCPeer, TrackingProblem, quiet_stdout
from controller.reference import Reference
from model import SWAY, sway_deg
from tests.helpers import OSQP_TIGHT


@pytest.fixture(scope="module")
def problem(cfg):
    return TrackingProblem.build(cfg.plant, cfg.controller)


def test_the_problem_is_the_controllers_weights_and_limits(cfg, problem):
    w, lim = cfg.controller.weights, cfg.controller.limits
    np.testing.assert_array_equal(
        problem.Q, [*w.position, *w.velocity, w.sway, w.sway, w.sway_rate, w.sway_rate]
    )
    np.testing.assert_array_equal(problem.R, [w.force] * 3)
    np.testing.assert_allclose(problem.u_op + problem.u_min, lim.force_min)
    np.testing.assert_allclose(problem.u_op + problem.u_max, lim.force_max)
    sway = cfg.plant.l * np.sin(np.radians(lim.sway_deg))
    np.testing.assert_allclose(problem.x_max[SWAY], sway)
    np.testing.assert_allclose(problem.x_min[SWAY], -sway)
    assert np.isinf(np.delete(problem.x_max, [6, 7])).all()
    with pytest.raises(ValueError, match="diagonal Q"):  # the payload weights are not
        TrackingProblem.build(cfg.plant, load_config("config/default.yaml").controller)


@pytest.mark.usefixtures("tinympc")
def test_tinympc_solves_the_plain_qp_as_osqp(cfg, problem):
    x = tilted_state(cfg, 5.0, "y")
    reference = Reference(cfg.controller.reference, cfg.controller.limits, np.zeros(3))
    reference.set_target(0.0, (0.5, 0.0, 0.0))
    x_ref = problem.xi_ref(reference.sample(0.0, cfg.controller.dt, problem.N))

    tiny = TinyMPCPeer(
        problem,
        bench_run.TINYMPC_RHO,
        abs_pri_tol=1e-7,
        abs_dua_tol=1e-7,
        max_iter=50000,
        check_termination=1,
    )
    with quiet_stdout():
        tiny.step(x, x_ref)
    assert tiny.solved
    terminal, linear = tiny.terminal()
    osqp_peer = SparseOSQPPeer(problem, OSQP_TIGHT, terminal=terminal, terminal_linear=linear)
    osqp_peer.step(x, x_ref)
    assert osqp_peer.result.info.status == "solved"

    x_t, u_t = tiny.trajectory()
    x_o, u_o = osqp_peer.trajectory()
    at_bound = np.isclose(u_o[:, 0], problem.u_min[0], atol=1e-6)
    assert 0 < at_bound.sum() < problem.N  # partly active: the constraint matters
    np.testing.assert_allclose(u_t, u_o, atol=1e-3)  # N, of forces up to 40 N
    np.testing.assert_allclose(x_t, x_o, atol=1e-5)

    # Called through its pybind object directly (the bench's fastest TinyMPC row), the
    # same solver gives the same answer.
    direct = TinyMPCPeer(
        problem, bench_run.TINYMPC_RHO, direct=True, abs_pri_tol=1e-7, abs_dua_tol=1e-7,
        max_iter=50000, check_termination=1,
    )  # fmt: skip
    with quiet_stdout():
        direct.step(x, x_ref)
    np.testing.assert_allclose(direct.trajectory()[1], u_t, atol=1e-9)


@pytest.mark.usefixtures("tinympc")
def test_the_bench_loop_moves_within_its_constraints(cfg, problem):
    target = (0.2, 0.0, 0.0)
    law, _, extra = bench_run.tinympc_law(cfg, problem)
    plans = []
    with quiet_stdout():  # 4 s: the shipped sway weight (3200) settles it in 2.5-4 s
        trace = run_loop(
            cfg,
            target,
            4.0,
            controller=law,
            x0=tilted_state(cfg, 5.0, "y"),
            after_step=lambda k, t, c: plans.append(c.solver.trajectory()),
        )
    lim = cfg.controller.limits
    assert np.all(trace.u >= np.asarray(lim.force_min) - 1e-9)
    assert np.all(trace.u <= np.asarray(lim.force_max) + 1e-9)
    box = problem.x_max[SWAY]
    for (x_plan, u_plan), solved in zip(plans, extra["solved"], strict=True):
        # TinyMPC's own answer (its ADMM's projected copies), before the bench's clip.
        assert np.all(u_plan >= problem.u_min - 1e-9) and np.all(u_plan <= problem.u_max + 1e-9)
        assert np.all(np.abs(x_plan[:, SWAY]) <= box + 1e-9)
        if solved:  # a trajectory of the model
            x_next = x_plan[:-1] @ problem.A.T + u_plan @ problem.B.T
            np.testing.assert_allclose(x_plan[1:], x_next, atol=1e-5)
        else:  # only where the plan's sway reaches its box, where the ADMM is slow
            assert np.isclose(np.abs(x_plan[:, SWAY]).max(), box.max(), atol=1e-6)
    assert sum(not s for s in extra["solved"]) <= 0.05 * len(plans)
    assert max(extra["iterations"]) <= bench_run.TINYMPC_SETTINGS["max_iter"]
    # It moves: from 0.2 m away to within 5 mm, the pole upright again.
    assert np.linalg.norm(trace.final[:3] - target) < 5e-3
    assert sway_deg(trace.final, cfg.plant.l) < 0.1
    assert np.any(trace.u[:, 0] <= lim.force_min[0] + 1e-9)  # the force box did bind
