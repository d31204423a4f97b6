"""The filter after a switch of linearisation (the hoisting crane's rope rescheduled:
``DisturbanceEstimator.continue_from``): it starts from its model's steady posterior, so
the covariance's memo finds its cycle within a few periods of each switch (it took 35–58
periods of full Kalman corrections when it started from the prior P0 at a posterior's
time), and its estimate converges to what the prior start gives."""

from __future__ import annotations

import numpy as np

from antisway.closed_loop import run_loop
from controller import AntiSwayController
from controller.estimator import DisturbanceEstimator
from model import NX
from sim import Simulator
from tests.helpers import config

#: A lift while travelling, then a lowering back: the rope 2 m → 1 m → 2 m.
LIFT = [(0.0, (1.0, 0.5, -1.0)), (6.0, (0.0, 0.0, -2.0))]
#: The most periods after a switch whose posterior is not memoised (one, measured).
FEW = 2


def test_the_covariance_is_memoised_again_within_a_few_periods_of_each_switch():
    cfg = config("crane_hoist.yaml")
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    lengths, memoised = [], []

    def after(k, t, c):
        lengths.append(c.model.length)
        memoised.append(c.estimator._node is not None)

    run_loop(cfg, LIFT, 12.0, controller=ctl, after_step=after)
    lengths, memoised = np.array(lengths), np.array(memoised)
    switches = np.flatnonzero(np.diff(lengths) != 0) + 1
    assert len(switches) >= 4, switches  # the rope passes several lengths each way
    for s in switches:
        assert memoised[s : s + FEW + 1].any(), (s, memoised[s : s + 60].tolist())
    assert np.count_nonzero(~memoised) <= FEW * (len(switches) + 1)


def test_the_estimate_after_a_switch_converges_to_the_prior_starts():
    """Two filters of the next length go on from the crane's filter mid-lift, one from the
    steady posterior (continue_from), one from the prior P0 (as before); fed the same
    samples and forces to the end of the lift and after, their estimates meet, and their
    covariances agree to the memo's tolerance (the prior start's cycle is found, and
    frozen, within SAME_COVARIANCE of one period to the next: ~1e-6 of the steady one)."""
    cfg = config("crane_hoist.yaml")
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    sim = Simulator(cfg.truth, cfg.rig_sim, cfg.controller.dt, cfg.sim_sensors)
    ctl.set_target(LIFT[0][1])
    for _ in range(60):  # 1.2 s into the lift
        sim.step(ctl.step(sim.t, sim.measure()))
    model = ctl.model.rescheduled(ctl.estimate) or ctl.model
    posterior = DisturbanceEstimator(model, ctl.settings, ctl.sensors)
    prior = DisturbanceEstimator(model, ctl.settings, ctl.sensors)
    posterior.continue_from(ctl.estimator)
    prior.continue_from(ctl.estimator)
    prior.P, prior._node = prior.P0, None  # the old start: P0 at the posterior's time
    u = ctl.step(sim.t, sim.measure())  # the force the loop sends; both filters see it
    gaps, errors = [], []
    for _ in range(400):  # 8 s: the lift's end and its rest
        sim.step(u)
        samples = sim.measure()
        z = [f.update(sim.t, samples, u) for f in (posterior, prior)]
        gaps.append(np.abs(z[0] - z[1]).max())
        errors.append([np.abs(zi[:NX] - sim.state).max() for zi in z])
        u = ctl.step(sim.t, samples)
    assert gaps[0] > 0.0  # they start apart (a different covariance, another gain)
    assert gaps[-1] < 1e-4 * gaps[0], (gaps[0], gaps[-1])
    errors = np.array(errors)
    assert errors[:, 0].mean() <= 1.05 * errors[:, 1].mean()  # no worse against the truth
    np.testing.assert_allclose(posterior.P, prior.P, rtol=0, atol=1e-5 * np.abs(prior.P).max())
