"""Retargets at any moment, as properties (hypothesis): random targets, moments and
per-move limits, both configurations, the real controller against the nonlinear plant."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from ruckig import InputParameter, Ruckig, Trajectory

from antisway.closed_loop import run_loop
from controller import AntiSwayController, Limits, Reference, ReferenceLimits, TargetError
from model import POS, sway_deg
from model.hoist import LENGTH, load_position
from tests.helpers import config

WORKSPACE = Limits()
#: Targets drawn a little beyond the workspace too, so refusals are exercised.
coordinate = st.floats(-1.2, 1.2, allow_nan=False)
targets = st.tuples(coordinate, coordinate, st.floats(-0.6, 1.1, allow_nan=False))
positive = st.floats(0.05, 5.0, allow_nan=False)
move_limits = st.one_of(
    st.none(),
    st.builds(
        ReferenceLimits,
        velocity=st.tuples(positive, positive, positive),
        acceleration=st.tuples(positive, positive, positive),
        jerk=st.tuples(st.floats(0.5, 50.0), st.floats(0.5, 50.0), st.floats(0.5, 50.0)),
    ),
)
#: (delay since the last event in control periods, target, per-move limits)
events = st.lists(st.tuples(st.integers(0, 120), targets, move_limits), min_size=1, max_size=5)


def _snapshot(ref: Reference) -> tuple:
    times = ref.start_time + np.linspace(0.0, 4.0, 17)
    samples = [ref.sample(t, 0.005, 3) for t in times]
    return (
        ref.version,
        ref.end_time(),
        tuple(ref.target),
        tuple(np.concatenate([np.ravel(s.position) for s in samples])),
        tuple(np.concatenate([np.ravel(s.velocity) for s in samples])),
    )


@pytest.mark.parametrize("name", ["default.yaml", "hanging.yaml"])
@settings(max_examples=10, suppress_health_check=[HealthCheck.too_slow])
@given(plan=events)
def test_retargets_at_random_moments_end_at_the_last_accepted_target(name, plan):
    cfg = config(name)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    dt = cfg.controller.dt
    schedule, k = {}, 0
    for delay, target, limits in plan:
        k += delay
        schedule.setdefault(k, []).append((target, limits))
    accepted: list[np.ndarray] = []

    def on_step(step: int, c: AntiSwayController) -> None:
        for target, limits in schedule.get(step, []):
            before = _snapshot(c.reference)
            try:
                c.set_target(target, limits)
            except TargetError:
                assert _snapshot(c.reference) == before  # a refusal changes nothing
            else:
                accepted.append(np.asarray(target))

    settle_s = 8.0 if cfg.plant.configuration == "hanging" else 5.0
    duration = (k + 1) * dt + settle_s
    trace = run_loop(cfg, (0.0, 0.0, 0.0), duration, controller=ctl, on_step=on_step)
    # the initial target is the origin (accepted); the run may not settle if a per-move
    # limit makes the last move slower than the run: then only finiteness is asserted
    assert np.all(np.isfinite(trace.u))
    if ctl.reference.end_time() + 2.0 < trace.t[-1]:
        last = accepted[-1] if accepted else np.zeros(3)
        assert np.linalg.norm(trace.final[POS] - last) < 0.01
        assert sway_deg(trace.final[None, :], cfg.truth.l)[0] < 0.5


#: The hoisting crane's load targets (its frame: the load hangs at z = −2 m at the start;
#: the winch's range puts it at −3 … −0.5 m), drawn a little beyond it too.
load_targets = st.tuples(coordinate, coordinate, st.floats(-3.3, -0.3, allow_nan=False))
#: (delay since the last event in control periods, target)
load_events = st.lists(st.tuples(st.integers(0, 80), load_targets), min_size=1, max_size=4)


@settings(max_examples=8, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(plan=load_events)
# Where the load already rests, at the start and again after a move (found by a review:
# a path of one sample had no setpoint to check in speed mode, and set_target raised)
@example(plan=[(0, (0.0, 0.0, -2.0))])
@example(plan=[(0, (0.5, 0.0, -1.5)), (150, (0.5, 0.0, -1.5))])
def test_the_hoisting_crane_retargets_at_random_moments_to_the_last_accepted_target(plan):
    """The shipped hoisting crane (speed-mode drives, its camera): the load ends at the
    last target it accepted, still; a refusal changes nothing."""
    cfg = config("crane_hoist.yaml")
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    schedule, k = {}, 0
    for delay, target in plan:
        k += delay
        schedule.setdefault(k, []).append(target)
    rest = np.array([0.0, 0.0, -cfg.rig_sim.initial_state[LENGTH]])
    accepted = [rest]

    def on_step(step: int, c: AntiSwayController) -> None:
        for target in schedule.get(step, []):
            before = _snapshot(c.reference)
            try:
                c.set_target(target)
            except TargetError:
                assert _snapshot(c.reference) == before
            else:
                accepted.append(np.asarray(target))

    duration = (k + 1) * cfg.controller.dt + 9.0
    trace = run_loop(cfg, rest, duration, controller=ctl, on_step=on_step)
    assert np.all(np.isfinite(trace.u))
    if ctl.reference.end_time() + 3.0 < trace.t[-1]:
        assert np.linalg.norm(load_position(trace.final) - accepted[-1]) < 0.01
        assert sway_deg(trace.final[None, :], trace.final[LENGTH])[0] < 0.1


@settings(max_examples=60)
@given(
    first=targets,
    second=targets,
    moment=st.floats(0.0, 3.0),
    limits=move_limits,
)
# After the move has ended: the path's state must be exact rest (found by hypothesis:
# the last segment's rounding, 1e-16 m/s, made Ruckig plan a 12 mm detour, or fail).
@example(first=(0.5, 0.5, 0.5), second=(0.5, 0.5, 0.5625), moment=2.0, limits=None)
@example(
    first=(0.6192550024382322, 0.2821325045802025, 0.6192550024382322),
    second=(0.6192550024382322, 0.2821325045802025, 0.6192550024382322),
    moment=2.0,
    limits=None,
)
def test_a_retarget_follows_ruckigs_own_profile_from_the_state_it_had(
    first, second, moment, limits
):
    """Unsmoothed, the path after a retarget is Ruckig's trajectory from the path's state
    at that moment (brake and acceleration pre-phases included), at any time after."""
    ref = Reference(ReferenceLimits(), WORKSPACE, np.zeros(3))
    try:
        ref.set_target(0.0, first)
    except TargetError:
        return
    p, v, a = ref.at(moment)
    try:
        ref.set_target(moment, second, limits)
    except TargetError:
        return
    used = limits or ReferenceLimits()
    inp = InputParameter(3)
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(p), list(v), list(a)
    inp.target_position = list(second)
    inp.max_velocity, inp.max_acceleration = list(used.velocity), list(used.acceleration)
    inp.max_jerk = list(used.jerk)
    trajectory = Trajectory(3)
    Ruckig(3).calculate(inp, trajectory)
    for tau in np.linspace(0.0, trajectory.duration, 23):
        expected = trajectory.at_time(tau)
        got = ref.at(moment + tau)
        for e, g in zip(expected, got, strict=True):
            np.testing.assert_allclose(g, e, atol=1e-7)


@settings(max_examples=40)
@given(plan=events, smoothing=st.floats(0.01, 0.3))
# The same target again while the smoothed path is still arriving: no profile, but the
# move is not over (found by hypothesis: the path jumped to the target at rest).
@example(plan=[(0, (0.0, 0.5, 0.0), None), (113, (0.0, 0.5, 0.0), None)], smoothing=0.25)
def test_a_smoothed_path_stays_continuous_up_to_its_jerk_across_retargets(plan, smoothing):
    ref = Reference(ReferenceLimits(), WORKSPACE, np.zeros(3), smoothing_s=smoothing)
    t = 0.0
    for delay, target, limits in plan:
        t += delay * 0.01
        before = ref.sample(t, 1e-3, 1)
        try:
            ref.set_target(t, target, limits)
        except TargetError:
            continue
        after = ref.sample(t, 1e-3, 1)
        for name in ("position", "velocity", "acceleration", "jerk"):
            np.testing.assert_allclose(
                getattr(after, name)[0], getattr(before, name)[0], atol=1e-6, err_msg=name
            )
    end = ref.sample(ref.end_time() + 1.0, 0.01, 1)
    np.testing.assert_allclose(end.position[0], ref.target, atol=1e-9)
