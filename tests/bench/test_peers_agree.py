"""The benchmark's peers solve our problem, to the same answer (not timed).

* The peers' Δu-form problem has the same cost as our controller's (the DARE of the
  Δu form is ours plus R on the last force), so where no constraint binds, the
  textbook sparse OSQP peer's first force equals our controller's.
* TinyMPC, given Q − ρI and S − ρI, solves exactly the QP that the sparse OSQP peer
  poses with TinyMPC's own terminal cost, with the force box partly active.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.peers import RateProblem, SparseOSQPPeer, TinyMPCPeer, quiet_stdout
from controller import AntiSwayController
from controller.qp import lqr_terms
from controller.reference import Reference
from model import NX, POS, SWAY
from tests.helpers import OSQP_TIGHT


@pytest.fixture(scope="module")
def problem(cfg):
    return RateProblem.build(cfg.plant, cfg.controller)


def tilted(cfg, deg=5.0):
    x = np.zeros(NX)
    x[SWAY] = 0.0, cfg.plant.l * np.sin(np.radians(deg))
    return x


def test_terminal_cost_is_ours_plus_the_last_force_weight(cfg, problem):
    _, _, P, _, _, _, R, _ = lqr_terms(cfg.plant, cfg.controller)
    expected = P.copy()
    expected[10:, 10:] += R
    np.testing.assert_allclose(problem.P, expected, rtol=1e-7, atol=1e-9 * np.abs(P).max())


def test_sparse_osqp_peer_gives_our_controllers_force(cfg, problem):
    target = (0.1, 0.0, 0.0)  # from 0.2 m on, the first force's plan reaches its limit
    x = tilted(cfg)
    # The bare MPC law: the disturbance estimator (which filters the state) off.
    estimator = dataclasses.replace(cfg.controller.estimator, enabled=False)
    ctl = AntiSwayController(
        cfg.plant, dataclasses.replace(cfg.controller, estimator=estimator), cfg.sensors
    )
    ctl.set_target(target)
    u_ours = ctl.step(0.0, x)
    assert ctl.stats.law == "mpc" and ctl.stats.active == ()

    reference = Reference(cfg.controller.reference, cfg.controller.limits, x[POS])
    reference.set_target(0.0, target)
    xi_ref = problem.xi_ref(reference.sample(0.0, cfg.controller.dt, problem.N))
    peer = SparseOSQPPeer(problem, OSQP_TIGHT)
    w = peer.step(problem.xi0(x, problem.u_op), xi_ref)
    assert peer.result.info.status == "solved"
    u_peer = problem.u_op + w
    assert np.linalg.norm(u_ours - problem.u_op) > 1.0  # a real move, not a trivial zero
    np.testing.assert_allclose(u_peer, u_ours, atol=1e-5)  # N


@pytest.mark.usefixtures("tinympc")
@pytest.mark.parametrize("rho", [0.03, 0.3])
def test_tinympc_solves_the_same_qp_as_osqp(cfg, problem, rho):
    # A force box of ±3.3 N on x binds on part of the horizon for this start.
    lo, hi = problem.xi_min.copy(), problem.xi_max.copy()
    lo[10:], hi[10:] = -3.3, 3.3
    tight = dataclasses.replace(problem, xi_min=lo, xi_max=hi)
    x = tilted(cfg)
    x[POS] = -0.3, 0.0, 0.0
    reference = Reference(cfg.controller.reference, cfg.controller.limits, np.zeros(3))
    xi_ref = tight.xi_ref(reference.sample(0.0, cfg.controller.dt, tight.N))
    xi0 = tight.xi0(x, tight.u_op)

    tiny = TinyMPCPeer(
        tight, rho, abs_pri_tol=1e-7, abs_dua_tol=1e-7, max_iter=50000, check_termination=1
    )
    with quiet_stdout():
        tiny.step(xi0, xi_ref)
    assert tiny.solved
    terminal, linear = tiny.terminal()
    osqp_peer = SparseOSQPPeer(tight, OSQP_TIGHT, terminal=terminal, terminal_linear=linear)
    osqp_peer.step(xi0, xi_ref)
    assert osqp_peer.result.info.status == "solved"

    xi_t, w_t = tiny.trajectory()
    xi_o, w_o = osqp_peer.trajectory()
    at_bound = np.isclose(xi_o[1:, 10], hi[10], atol=1e-6)
    assert 0 < at_bound.sum() < tight.N  # partly active: the constraint matters
    np.testing.assert_allclose(w_t, w_o, atol=1e-4)
    np.testing.assert_allclose(xi_t, xi_o, atol=1e-4)
