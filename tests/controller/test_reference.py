"""The Ruckig reference: exact samples, continuity on retarget, the workspace, the caps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import InputParameter, Result, Ruckig, Trajectory

from controller import Limits, Reference, ReferenceLimits, TargetError
from controller.reference import _position_span

LIMITS = ReferenceLimits()
WORKSPACE = Limits()


def _reference(**kw) -> Reference:
    return Reference(LIMITS, WORKSPACE, np.zeros(3), **kw)


def _ruckig(start, target, t):
    """Ruckig's own profile from ``start`` = (p, v, a) to ``target`` at rest under
    LIMITS, at time t from its start: (p, v, a)."""
    inp = InputParameter(3)
    inp.current_position, inp.current_velocity, inp.current_acceleration = start
    inp.target_position = target
    inp.max_velocity = LIMITS.velocity
    inp.max_acceleration = LIMITS.acceleration
    inp.max_jerk = LIMITS.jerk
    trajectory = Trajectory(3)
    assert Ruckig(3).calculate(inp, trajectory) == Result.Working
    return [np.array(x) for x in trajectory.at_time(min(t, trajectory.duration))]


def test_samples_equal_ruckig_on_and_off_the_grid():
    """Samples of a move retargeted mid-way, on its grid and off it, against Ruckig's
    profiles computed here: the first from rest, the second from the first's state at
    the retarget."""
    ref = _reference()
    first, second = [0.5, -0.3, 0.2], [-0.2, 0.3, 0.1]
    ref.set_target(0.0, first)
    ref.set_target(0.4, second)  # mid-move
    at_retarget = _ruckig(([0.0] * 3, [0.0] * 3, [0.0] * 3), first, 0.4)
    times = np.r_[np.arange(0.4, 3.0, 0.05), [0.4013, 1.2345, 2.0001]]
    for t0 in times:
        s = ref.sample(t0, 0.005, 40)
        for k in (0, 7, 40):
            p, v, a = _ruckig(at_retarget, second, t0 + 0.005 * k - 0.4)
            np.testing.assert_allclose(s.position[k], p, atol=1e-9)
            np.testing.assert_allclose(s.velocity[k], v, atol=1e-9)
            np.testing.assert_allclose(s.acceleration[k], a, atol=1e-9)
    # jerk: the derivative of Ruckig's acceleration
    s = ref.sample(0.5, 0.001, 10)
    acc = np.array([_ruckig(at_retarget, second, 0.1 + 1e-4 * i)[2] for i in range(3)])
    assert np.all(np.abs((acc[2] - acc[0]) / 2e-4 - s.jerk[0]) < 1e-6 + 1e-3 * np.abs(s.jerk[0]))


def test_a_new_target_mid_move_keeps_position_velocity_and_acceleration_continuous():
    ref = _reference()
    ref.set_target(0.0, [0.5, 0.0, 0.0])
    before = ref.at(0.3)
    ref.set_target(0.3, [0.0, 0.4, 0.2])
    after = ref.at(0.3)
    for b, a in zip(before, after, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    assert np.abs(before[1]).max() > 0.1  # it really was moving
    np.testing.assert_allclose(ref.at(ref.end_time() + 1.0)[0], [0.0, 0.4, 0.2])


@pytest.mark.parametrize(
    "target", [[1.5, 0, 0], [0, -1.2, 0], [0, 0, 1.01], [np.nan, 0, 0], [1, 2]]
)
def test_targets_outside_the_workspace_or_malformed_are_rejected(target):
    ref = _reference()
    with pytest.raises(TargetError):
        ref.set_target(0.0, target)
    assert ref.duration() == 0.0  # nothing planned


def test_a_trajectory_that_would_leave_the_workspace_is_rejected():
    ref = _reference()
    ref.reset(0.0, [0.9, 0.0, 0.0], [1.0, 0.0, 0.0])  # at 1 m/s, 0.1 m from the edge
    # Braking at 2 m/s² takes 0.25 m: any plan from here passes x = 1.
    with pytest.raises(TargetError, match="leave the workspace"):
        ref.set_target(0.0, [0.5, 0.0, 0.0])


def test_reset_from_a_moving_state_brakes_without_a_jump():
    ref = _reference()
    ref.reset(1.0, [0.1, 0.2, 0.3], [0.5, -0.2, 0.0])
    p, v, _ = ref.at(1.0)
    np.testing.assert_allclose(p, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(v, [0.5, -0.2, 0.0])
    end = ref.at(ref.end_time())
    np.testing.assert_allclose(end[1], 0.0, atol=1e-12)
    assert end[0][0] > 0.1 and end[0][1] < 0.2  # it stops ahead, where braking ends


def test_the_sway_cap_bounds_the_horizontal_acceleration_in_any_direction():
    cap = 1.0
    ref = Reference(
        ReferenceLimits(acceleration=(5, 5, 5)), WORKSPACE, np.zeros(3), max_horizontal_accel=cap
    )
    ref.set_target(0.0, [0.6, 0.4, 0.0])
    s = ref.sample(0.0, 0.005, int(ref.end_time() / 0.005) + 1)
    assert np.hypot(s.acceleration[:, 0], s.acceleration[:, 1]).max() <= cap * (1 + 1e-9)
    free = Reference(ReferenceLimits(acceleration=(5, 5, 5)), WORKSPACE, np.zeros(3))
    assert free.set_target(0.0, [0.6, 0.4, 0.0]) < ref.duration()


def _one_axis(p, v, a, target, v_max, a_max, j_max) -> Trajectory:
    inp = InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [p], [v], [a]
    inp.target_position = [target]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v_max], [a_max], [j_max]
    trajectory = Trajectory(1)
    Ruckig(1).calculate(inp, trajectory)
    return trajectory


def _sampled_span(trajectory: Trajectory, n: int = 4001) -> tuple[float, float]:
    """Ruckig's own evaluation of its profile on a dense grid (independent of the span's
    closed form)."""
    p = [trajectory.at_time(t)[0][0] for t in np.linspace(0.0, trajectory.duration, n)]
    return min(p), max(p)


def test_a_retarget_at_speed_that_overshoots_the_workspace_is_refused():
    """pantor/ruckig#215: moving at 0.4 m/s towards −1.0 from −1.23 under a small
    acceleration limit, the profile brakes past the target to +0.0998 m, which Ruckig's
    position_extrema misses (it reports −0.387). The workspace check reads the profile's
    phases instead, so a box ending at −0.3 refuses the move."""
    trajectory = _one_axis(-1.23, 0.4, 0.0, -1.0, 0.4, 1 / 16, 0.25)
    assert trajectory.position_extrema[0].max < -0.38  # the upstream miss, still there
    assert _sampled_span(trajectory)[1] == pytest.approx(0.0998, abs=1e-4)
    limits = ReferenceLimits(velocity=(0.4,) * 3, acceleration=(1 / 16,) * 3, jerk=(0.25,) * 3)
    box = Limits(workspace_min=(-2.0, -2.0, -2.0), workspace_max=(-0.3, 1.0, 1.0))
    ref = Reference(limits, box, (-1.23, 0.0, 0.0))
    ref.reset(0.0, (-1.23, 0.0, 0.0), (0.4, 0.0, 0.0))  # moving at 0.4 m/s
    with pytest.raises(TargetError, match="leave the workspace on x"):
        ref.set_target(0.0, (-1.0, 0.0, 0.0))


@settings(max_examples=300, deadline=None)
@given(
    p=st.floats(-1, 1),
    v=st.floats(-1, 1),
    a=st.floats(-2, 2),
    target=st.floats(-1, 1),
    v_max=st.floats(0.1, 1.5),
    a_max=st.floats(0.05, 3.0),
    j_max=st.floats(0.2, 30.0),
)
def test_the_workspace_check_reads_a_profiles_exact_position_span(
    p, v, a, target, v_max, a_max, j_max
):
    """Over random starts at speed (brake pre-phases included), the span the check reads
    holds every position Ruckig's profile takes, and no more than the grid's resolution
    beyond (a peak between two samples)."""
    trajectory = _one_axis(p, v, a, target, v_max, a_max, j_max)
    if not np.isfinite(trajectory.duration):
        return
    low, high = _position_span(trajectory.profiles[0][0])
    sampled_low, sampled_high = _sampled_span(trajectory)
    assert low <= sampled_low + 1e-9 and high >= sampled_high - 1e-9
    resolution = (v_max + abs(v)) * trajectory.duration / 4000
    assert sampled_low - low <= resolution and high - sampled_high <= resolution


@pytest.mark.parametrize("smoothing_s", [0.0, 0.2])
def test_a_move_branching_ahead_leaves_the_path_before_it_as_it_was(smoothing_s):
    """A move planned to branch off later (as the node's planner does, ahead of the last
    state) keeps the path the steps read until then: the old move's, exactly."""
    limits = ReferenceLimits(velocity=(1.0,) * 3, acceleration=(2.0,) * 3, jerk=(20.0,) * 3)
    ref = Reference(limits, Limits(), (0.0, 0.0, 0.0), smoothing_s=smoothing_s)
    ref.set_target(0.0, (0.5, 0.0, 0.0))
    now, branch = 0.05, 0.15  # across the first jerk phase's end (at a/j = 0.1 s)
    times = np.linspace(now, branch, 11)[:-1]  # the branch's instant is the new move's
    before = ref.samples_at(times).columns()
    ref.set_target(branch, (0.0, 0.4, 0.0))
    for was, after in zip(before, ref.samples_at(times).columns(), strict=True):
        np.testing.assert_allclose(after, was, rtol=0, atol=1e-12)
