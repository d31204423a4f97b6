"""Fallbacks when OSQP fails, and live re-tuning."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from antisway.closed_loop import run_loop, tilted_state
from controller import AntiSwayController
from model import NX, POS, sway_deg
from sim import Simulator
from tests.helpers import config

TARGET = [0.5, 0.0, 0.0]


def test_osqp_failing_falls_back_to_the_shifted_plan_then_lqr_and_the_pole_stays_up(inverted):
    ctl = AntiSwayController(inverted.plant, inverted.controller, inverted.sensors)
    # One ADMM iteration, never checked, and a sway limit below the planned lean: once the
    # lean passes 8° the QP's correction is needed, and one iteration cannot give it.
    broken = replace(
        inverted.controller,
        solver=replace(inverted.controller.solver, max_iter=1, check_termination=0),
        limits=replace(inverted.controller.limits, sway_deg=8.0),
    )
    fail_from = 100

    def on_step(k, c):
        if k == fail_from:
            c.retune(broken)

    trace = run_loop(inverted, TARGET, duration=4.0, controller=ctl, on_step=on_step)
    laws = trace.laws
    assert laws[fail_from - 1] == "mpc"
    # Right after the failure: the previous plan, shifted, for at most N−1 steps, then LQR.
    n = inverted.controller.horizon
    # (A warm start that is already optimal still passes OSQP's one check: nothing binds
    # about the plan until the predicted lean reaches the new limit.)
    first = laws.index("shifted", fail_from)
    assert set(laws[fail_from:first]) == {"mpc"}
    assert laws[first : first + n - 1] == ["shifted"] * (n - 1)
    rest = laws[first + n - 1 :]
    # LQR while the move needs it; once at rest one ADMM iteration can be enough again.
    assert rest[:50] == ["lqr"] * 50 and "shifted" not in rest
    # It stays up (run_loop asserts no fall) though the fallbacks ignore the sway limit.
    assert trace.sway_deg.max() < inverted.sim.fault_angle_deg
    assert np.linalg.norm(trace.final[POS] - TARGET) < 0.01


def test_no_plan_to_shift_goes_straight_to_lqr(inverted):
    settings = replace(
        inverted.controller,
        solver=replace(inverted.controller.solver, max_iter=1, check_termination=0),
    )
    ctl = AntiSwayController(inverted.plant, settings, inverted.sensors)
    ctl.set_target(TARGET)
    ctl.step(
        0.0, np.r_[np.zeros(6), 0.3, 0.0, 0.0, 0.0]
    )  # needs the force limit: 1 iteration fails
    assert ctl.stats.law == "lqr"
    assert ctl.stats.status in ("maximum iterations reached", "run time limit reached")


def test_retuning_mid_run_changes_behaviour_with_no_missed_step(inverted):
    soft = config("default.yaml")
    stiff = replace(
        soft.controller, weights=replace(soft.controller.weights, position=(300.0,) * 3)
    )
    ctl = AntiSwayController(soft.plant, soft.controller, soft.sensors)
    tuning = ctl.prepare(stiff)  # built off the loop
    switch = 40
    steps = []

    def on_step(k, c):
        steps.append(k)
        if k == switch:
            c.apply(tuning)

    # From a tilt: the feedback has a deviation to act on (the plan alone needs none).
    tuned = run_loop(
        soft, TARGET, duration=2.0, x0=tilted_state(soft, 3.0), controller=ctl, on_step=on_step
    )
    plain = run_loop(soft, TARGET, duration=2.0, x0=tilted_state(soft, 3.0))
    assert steps == list(range(len(tuned.t)))  # every step ran, none skipped
    assert tuned.laws[switch:].count("mpc") > 0.95 * len(tuned.laws[switch:])
    np.testing.assert_array_equal(tuned.u[:switch], plain.u[:switch])
    assert np.abs(tuned.u[switch:] - plain.u[switch:]).max() > 0.1  # behaviour changed
    assert ctl.settings.weights.position == (300.0,) * 3


def test_retune_with_a_new_horizon_builds_a_new_solver(inverted):
    ctl = AntiSwayController(inverted.plant, inverted.controller, inverted.sensors)
    tuning = ctl.prepare(replace(inverted.controller, horizon=20))
    assert tuning.solver is not None
    same = ctl.prepare(
        replace(inverted.controller, weights=replace(inverted.controller.weights, sway=50.0))
    )
    assert same.solver is None  # values in place: same sparsity
    ctl.set_target(TARGET)
    ctl.apply(tuning)
    u = ctl.step(0.0, np.zeros(NX))
    assert ctl.stats.law == "mpc" and ctl.plan().shape == (21, 10) and np.all(np.isfinite(u))


def test_osqp_is_called_exactly_when_a_row_could_bind(inverted):
    """With no correction and no slack every row holds: that is the QP's optimum (its
    linear term is zero) and the step skips OSQP (0 iterations). When the sway limit is
    lowered below the running move's planned lean, rows bind and OSQP corrects."""
    free = run_loop(inverted, TARGET, duration=3.0)
    assert np.all(free.iterations == 0) and np.all(free.solve_time_us == 0.0)
    tight = replace(inverted.controller, limits=replace(inverted.controller.limits, sway_deg=8.0))
    active = []

    def on_step(k, c):
        if k == 100:
            c.retune(tight)
        if c.stats is not None:
            active.append((c.stats.iterations, c.stats.active, c.stats.slack))

    run_loop(inverted, TARGET, duration=3.0, on_step=on_step)
    called = [a for a in active if a[0] > 0]
    assert called, "the lowered limit never made OSQP run"
    assert any("sway" in kinds or slack > 0 for _, kinds, slack in called)
    assert all(kinds == () and slack == 0.0 for n, kinds, slack in active if n == 0)


def test_a_new_model_at_rest_after_the_move_sends_no_kick():
    """Re-tuned to another pole length once its move is over, the crane's controller
    goes on damping the swing it has: the plan stays the target at rest, and the force
    moves as little as in the steps before (a correction read from the swing's
    derivatives sent the force limit)."""
    cfg = config("hanging.yaml", ["sim.plant.l=1.3", "controller.plan.adapt_length=false"])
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    ctl.set_target([0.8, 0.0, 0.0])
    forces = []
    while sim.t < ctl.reference.end_time() + 0.2:
        forces.append(ctl.step(sim.t, sim.measure()))
        sim.step(forces[-1])
    assert sway_deg(sim.state, cfg.truth.l) > 0.3  # the wrong model left it swinging
    ctl.apply(ctl.prepare(ctl.settings, replace(ctl.plant, l=1.3)))
    before = np.abs(np.diff(np.array(forces[-10:])[:, 0])).max()
    after = []
    for _ in range(10):
        after.append(ctl.step(sim.t, sim.measure()))
        sim.step(after[-1])
    jump = np.abs(np.diff(np.array([forces[-1], *after])[:, 0])).max()
    assert jump < 3.0 * before + 1.0, (jump, before)


def test_a_new_model_mid_move_restarts_the_disturbance_and_the_payload_keeps_to_the_plan():
    """The inverted pole 30 % shorter than the model, its length given at 0.3 s into the
    move (perfect sensors): the disturbance the filter learnt meanwhile held the old
    model's error, and kept it pulled the payload 33 mm off the bent plan in the
    braking. Restarted, the payload keeps within a few mm; a re-tune of the settings
    alone keeps what the filter learnt."""
    cfg = config(
        "default.yaml",
        ["sim.plant.l=0.35", "sensors.preset=perfect", "controller.plan.adapt_length=false"],
    )
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    ctl.set_target([0.5, 0.0, 0.0])
    switch = round(0.3 / cfg.controller.dt)
    off_plan = []
    for k in range(round(2.0 / cfg.controller.dt)):
        if k == switch:
            learnt = ctl.estimator.disturbance.copy()
            ctl.retune(ctl.settings)
            np.testing.assert_array_equal(ctl.estimator.disturbance, learnt)
            assert np.abs(learnt).max() > 0.1  # N: the old model's error, booked
            ctl.apply(ctl.prepare(ctl.settings, replace(ctl.plant, l=0.35)))
            np.testing.assert_array_equal(ctl.estimator.disturbance, np.zeros(5))
        u = ctl.step(sim.t, sim.measure())
        if k > switch:
            x = sim.state
            reference = ctl.reference.sample(sim.t, cfg.controller.dt, 0).position[0]
            off_plan.append(abs(x[0] + x[6] - reference[0]))  # the sphere, x
        sim.step(u)
    assert max(off_plan) < 0.01, max(off_plan)


def test_a_new_model_mid_move_under_a_delay_is_no_jump_for_the_filter():
    """With two periods of delay compensated, a new model bends the plan from the state
    two periods ahead; the filter's predictions over the forces still in flight read
    the bent plan's drift across the bend (0.27 m of it once): the filter took a push,
    and the length fit dropped its window at every re-tune (a confident 0.75 m for
    0.35 m followed). Across the bend the filter predicts without the plan's drift."""
    cfg = config(
        "default.yaml",
        [
            "sim.plant.l=0.35",
            "sensors.preset=perfect",
            "controller.plan.adapt_length=false",
            "sim.actuator.delay_s=0.01",
            "controller.delay.steps=2",
            "controller.delay.identify=false",
        ],
    )
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    ctl.set_target([0.3, 0.0, 0.0])
    switch = round(0.2 / cfg.controller.dt)
    for k in range(round(0.6 / cfg.controller.dt)):
        if k == switch:
            assert ctl.estimator.jumps == 0
            ctl.apply(ctl.prepare(ctl.settings, replace(ctl.plant, l=0.35)))
        sim.step(ctl.step(sim.t, sim.measure()))
    assert ctl.estimator.jumps == 0
