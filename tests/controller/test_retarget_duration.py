"""A retarget mid-move takes about as long as Ruckig's own plan from the same state, and
overshoots no more (issue 18, item 6), within the horizontal acceleration cap.

The references here are the configs' own (their limits, horizontal acceleration and
jerk caps) but unsmoothed: the plan does not depend on the smoothing, which only reads
it through a moving average and so arrives one window later; unsmoothed, ``at`` is the
state a retarget plans from.
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from ruckig import InputParameter, Ruckig, Trajectory

from controller import Reference, TargetError, build_reference, horizontal_accel_cap
from controller.reference import SECOND_AVERAGE, payload_shaping
from tests.helpers import config

#: The issue's mid-move state on the hanging crane (m, m/s) and its new target (m).
ISSUE_POSITION = (0.574, 0.263, -0.045)
ISSUE_VELOCITY = (0.110, -0.406, 0.067)
ISSUE_TARGET = (-0.218, 0.267, -0.284)

#: (duration factor, overshoot allowance m) against plain Ruckig per config. On the
#: crane the per-axis limits (0.5 m/s²) keep |a_xy| within its 1.31 m/s² cap, so the
#: plan is Ruckig's own. On the inverted pole they do not (2 m/s² per axis, a 2.24 m/s²
#: cap): the cap is shared between x and y, slower than Ruckig's per-axis box allows.
BOUNDS = {"hanging.yaml": (1.3, 0.01), "default.yaml": (1.5, 0.15)}

coordinate = st.floats(-0.8, 0.8, allow_nan=False)
targets = st.tuples(coordinate, coordinate, st.floats(-0.4, 0.8, allow_nan=False))


def _crane(name: str) -> tuple[Reference, float, float]:
    """The config's reference, unsmoothed, at rest at the origin; its horizontal
    acceleration cap m/s² and jerk cap m/s³."""
    cfg = config(name)
    s = cfg.controller
    accel_cap = horizontal_accel_cap(s.limits, s.reference, cfg.plant)
    _, jerk_cap = payload_shaping(s.limits, s.reference, cfg.plant, s.dt)
    ref = Reference(
        s.reference,
        s.limits,
        np.zeros(3),
        max_horizontal_accel=accel_cap,
        max_horizontal_jerk=jerk_cap,
    )
    return ref, accel_cap, jerk_cap


def _plain_ruckig(name: str, state, target, accel_cap: float, jerk_cap: float) -> Trajectory:
    """Ruckig from ``state`` (p, v, a), each (3,), to ``target`` (3,) at rest, with the
    config's per-axis limits and x/y each capped alone at the horizontal caps."""
    limits = config(name).controller.reference
    inp = InputParameter(3)
    inp.current_position, inp.current_velocity, inp.current_acceleration = map(list, state)
    inp.target_position = list(target)
    inp.max_velocity = list(limits.velocity)
    acc, jerk = limits.acceleration, limits.jerk
    inp.max_acceleration = [min(acc[0], accel_cap), min(acc[1], accel_cap), acc[2]]
    inp.max_jerk = [min(jerk[0], jerk_cap), min(jerk[1], jerk_cap), jerk[2]]
    trajectory = Trajectory(3)
    Ruckig(3).calculate(inp, trajectory)
    return trajectory


def _overshoot(positions: np.ndarray, start, target) -> np.ndarray:
    """How far ``positions`` (n, 3) go beyond the box spanned by ``start`` and
    ``target`` (3,) on each axis, (3,) m."""
    lo, hi = np.minimum(start, target), np.maximum(start, target)
    return np.maximum(lo - positions.min(axis=0), positions.max(axis=0) - hi).clip(0.0)


def _check_retarget(name: str, ref: Reference, t: float, target, caps) -> None:
    """Retarget ``ref`` at ``t`` and compare it with plain Ruckig from its state there:
    duration, overshoot (BOUNDS) and |a_xy| against the cap."""
    factor, allowance = BOUNDS[name]
    state = ref.at(t)
    duration = ref.set_target(t, target)
    plain = _plain_ruckig(name, state, target, *caps)
    assert duration <= factor * plain.duration + 1e-9
    path = ref.samples_at(t + np.linspace(0.0, duration, 600))
    ruckig = np.array([plain.at_time(s)[0] for s in np.linspace(0.0, plain.duration, 600)])
    excess = _overshoot(path.position, state[0], target) - _overshoot(ruckig, state[0], target)
    assert excess.max() <= allowance
    horizontal = np.hypot(path.acceleration[:, 0], path.acceleration[:, 1])
    assert horizontal.max() <= caps[0] * (1.0 + 1e-9)


def test_the_issues_retarget_on_the_crane_takes_as_long_as_plain_ruckig():
    """Issue 18.6 from its position and velocity (the reset starts at rest in
    acceleration): the y limit was 10 % of the cap, as the line to the target is along
    x, so the plan braked y's 0.41 m/s at 0.13 m/s²: 7.7 s against 3.1 s, 0.43 m further
    past the start."""
    name = "hanging.yaml"
    ref, *caps = _crane(name)
    ref.reset(0.0, ISSUE_POSITION, ISSUE_VELOCITY)
    plain = _plain_ruckig(name, ref.at(0.0), ISSUE_TARGET, *caps)
    _check_retarget(name, ref, 0.0, ISSUE_TARGET, caps)
    # the controller's own reference, smoothed: the same plan, one window later
    cfg = config(name)
    smoothed = build_reference(cfg.plant, cfg.controller)
    smoothed.reset(0.0, ISSUE_POSITION, ISSUE_VELOCITY)
    window = smoothed.smoothing_s * (1.0 + SECOND_AVERAGE)
    assert smoothed.set_target(0.0, ISSUE_TARGET) <= 1.3 * plain.duration + window


@settings(max_examples=40)
@given(
    name=st.sampled_from(sorted(BOUNDS)),
    first=targets,
    moment=st.floats(0.0, 1.0),
    second=targets,
)
# Found on the old shares (by the line to the target): 3.4 times Ruckig's, 0.66 m past.
@example(
    name="hanging.yaml",
    first=(0.1318, 0.65, 0.455),
    moment=0.5184,
    second=(0.7492, 0.3853, 0.7049),
)
# The old shares left y below its acceleration at the retarget: braking it to its share
# while x rose to its own took |a_xy| 3 % past the cap.
@example(
    name="default.yaml",
    first=(0.3923, -0.3984, 0.2331),
    moment=0.6288,
    second=(0.5061, 0.5002, 0.7923),
)
# Found by this test: a target at the point where the move had just started is no move,
# but the reference kept the first move's arrival (1.35 s against Ruckig's 0).
@example(name="default.yaml", first=(0.0, 0.0, 0.5), moment=0.0, second=(0.0, 0.0, 0.0))
def test_a_retarget_mid_move_takes_about_as_long_as_plain_ruckig(name, first, moment, second):
    """From any moment of a move (``moment`` as a fraction of it) to any target."""
    ref, *caps = _crane(name)
    try:
        duration = ref.set_target(0.0, first)
        ref.check_target(second)
    except TargetError:
        return
    try:
        _check_retarget(name, ref, moment * duration, second, caps)
    except TargetError:  # a profile leaving the workspace: refused, nothing to compare
        return
