"""The hoisting crane's plan (controller/hoist_plan.py): moves and retargets at random
moments as properties (hypothesis), its checks on a grid finer than its own, its
refusals, and the plan flown open loop on the nonlinear crane.

Arrays: states (n, 10) [x_T, y_T, L, ẋ_T, ẏ_T, L̇, x_AB, y_AB, ẋ_AB, ẏ_AB], inputs (n, 3)
[F_x, F_y, F_w] N, tension (n,) N. The trolley runs at z = 0, the load hangs at z < 0.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from controller.hoist_plan import (
    CHECK_ROUNDING,
    CHECK_SPACING_S,
    MIN_TENSION_FRACTION,
    HoistLimits,
    HoistPlan,
)
from controller.reference import Reference, TargetError
from controller.settings import Limits, ReferenceLimits
from model import NX, SettingsError
from model.hoist import HoistParams, hoist_functions

PARAMS = HoistParams()  # 10 kg trolley, 1 kg winch, 1 kg load, rope 0.3–2 m
WEIGHT = PARAMS.m_s * PARAMS.g
#: The grid the tests read the plan on, s: five samples per checked interval.
FINE_S = 0.001

coordinate = st.floats(-1.0, 1.0)
#: Load positions whose rope at rest is 0.5–1.8 m, inside the 0.3–2 m range with room for
#: the rope's lean (L = −z/cos) and a retarget's overshoot.
load_positions = st.tuples(coordinate, coordinate, st.floats(-1.8, -0.5))


def fine_times(plan: HoistPlan, start: float = 0.0) -> np.ndarray:
    """From ``start`` to 0.5 s past the plan's end every FINE_S (off the check grid)."""
    return start + FINE_S / 2 + FINE_S * np.arange(int((plan.end_time() + 0.5 - start) / FINE_S))


def between_samples(values: np.ndarray) -> float:
    """How far ``values`` (n,), on the FINE_S grid, can pass a bound between two samples
    CHECK_SPACING_S apart that both kept it: a value changing at most R per second
    passes the larger of two samples Δ apart by at most R·Δ/2 (R read off the grid)."""
    return np.abs(np.diff(values)).max() / FINE_S * CHECK_SPACING_S / 2


def assert_within(values, low, high):
    """low ≤ values ≤ high (either may be None) up to the check's rounding and what passes
    between its samples."""
    slack = between_samples(values)
    if low is not None:
        assert values.min() >= low * (1 - CHECK_ROUNDING) - slack, (values.min(), low, slack)
    if high is not None:
        assert values.max() <= high * (1 + CHECK_ROUNDING) + slack, (values.max(), high, slack)


def assert_checks_hold(plan: HoistPlan, limits: HoistLimits, times: np.ndarray):
    x, u, tension = plan.samples_at(times)
    assert_within(x[:, 2], PARAMS.length_min, PARAMS.length_max)
    assert_within(tension, MIN_TENSION_FRACTION * WEIGHT, None)
    for k in (0, 1):
        assert_within(np.abs(u[:, k]), None, limits.trolley_force_max)
    assert_within(np.abs(u[:, 2]), None, limits.winch_force_max)


def assert_at_rest_at(plan: HoistPlan, target):
    """At and after the plan's end: the load at the target, the trolley right above it on
    a rope L = 0 − z_target, nothing moving, no trolley force, the winch holding."""
    target = np.asarray(target)
    x, u, tension = plan.samples_at(plan.end_time() + np.array([0.0, 0.1, 10.0]))
    expected = np.zeros(NX)
    expected[:2] = target[:2]
    expected[2] = -target[2]
    np.testing.assert_allclose(x, np.tile(expected, (3, 1)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(u, np.tile([0.0, 0.0, -WEIGHT], (3, 1)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(tension, WEIGHT, rtol=1e-12)
    np.testing.assert_allclose(plan.target, target, rtol=0, atol=0)


def plan_values(plan: HoistPlan, times) -> np.ndarray:
    """States, inputs and tension side by side (n, 14)."""
    x, u, tension = plan.samples_at(times)
    return np.column_stack([x, u, tension])


# -- moves and retargets -------------------------------------------------------------------
#: Tight force limits: (trolley_force_max, winch_force_max) N, drawn so that some moves
#: need the gentler replans and some retargets are refused.
tight_limits = st.tuples(st.floats(8.0, 60.0), st.floats(1.1 * WEIGHT, 40.0))


@settings(max_examples=60)
@given(
    start=load_positions,
    first=load_positions,
    second=load_positions,
    when=st.floats(0.02, 1.2),
    tight=st.none() | tight_limits,
)
# Found by hypothesis: a retarget to the same target mid-move (the forces' rate jumps).
@example((0.0, 0.0, -1.8), (0.125, 0.0, -0.75), (0.125, 0.0, -0.75), 0.84375, (25.0, 12.0))
# Found by hypothesis: refused, braking the y axis at 1/16 of its jerk still needs 12.9 N.
@example((0.0, 0.0, -1.25), (0.0, 0.03125, -1.75), (0.0, 0.0, -1.0), 0.875, (12.0, 11.0))
def test_a_retarget_at_any_moment_is_continuous_keeps_the_checks_and_ends_still(
    start, first, second, when, tight
):
    """A move, then a new target at a random moment of it (or just after it).

    With the default limits and smoothing every target in range is accepted. With tight
    force limits and a fixed short smoothing (the default one would widen with a tighter
    limit and never need the replans), a retarget at speed may be refused: no gentler
    path keeps the limits from the state the old one is in. The old plan then stands."""
    limits = HoistLimits() if tight is None else HoistLimits(*tight)
    plan = HoistPlan(PARAMS, limits, start, smoothing_s=None if tight is None else 0.3)
    assert_at_rest_at(plan, start)
    duration = plan.set_target(0.0, first)
    assert plan.end_time() == pytest.approx(duration)
    assert_checks_hold(plan, limits, fine_times(plan))
    assert_at_rest_at(plan, first)
    t_retarget = when * duration
    old = plan_values(plan, [t_retarget])[0]

    try:
        plan.set_target(t_retarget, second)
    except TargetError as refused:
        assert tight is not None, refused
        assert "breaks a limit" in str(refused)
        event("retarget refused")
        assert_checks_hold(plan, limits, fine_times(plan, t_retarget))
        assert_at_rest_at(plan, first)
        return

    # Continuous: the new plan at the retarget is the old one, and just after it differs
    # from it by no more than its own rate over that moment (read on a grid as fine as the
    # moment, 2× for the rate's change). The forces' rate may jump there (the averaged
    # snap's slope follows the new profile's jerk), their value does not. Rounding: the
    # averaged path is a difference of integrals, 1e-9 of the values covers it.
    epsilon = 1e-7
    rounding = 1e-9 * (1 + np.abs(old))
    assert np.all(np.abs(plan_values(plan, [t_retarget])[0] - old) <= rounding)
    after = plan_values(plan, t_retarget + epsilon * np.arange(1, 12))
    rate = np.abs(np.diff(after, axis=0)).max(axis=0) / epsilon
    tolerance = 2 * rate * epsilon + rounding
    assert np.all(np.abs(after[0] - old) <= tolerance), (after[0] - old, tolerance)

    assert_checks_hold(plan, limits, fine_times(plan, t_retarget))
    assert_at_rest_at(plan, second)


def test_the_plan_sampled_on_a_grid_is_the_plan_at_those_times():
    plan = HoistPlan(PARAMS, load=(0.0, 0.0, -1.5))
    plan.set_target(0.0, (0.8, -0.4, -0.6))
    for t0 in (0.0, 0.3, plan.end_time() - 0.05):
        x, u, tension = plan.sample(t0, 0.01, 20)
        x_at, u_at, tension_at = plan.samples_at(t0 + 0.01 * np.arange(21))
        assert x.shape == (21, NX) and u.shape == (21, 3) and tension.shape == (21,)
        np.testing.assert_allclose(x, x_at, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(u, u_at, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(tension, tension_at, rtol=1e-12)
    assert np.abs(plan.sample(0.3, 0.01, 20)[0][:, 6:8]).max() > 1e-3  # the load leans


def test_a_move_too_hard_for_the_rope_is_replanned_gentler_not_refused():
    """Lowering with 12 m/s² allowed: the path as first planned would drop the load faster
    than the rope can follow (tension below its floor); the plan is the gentler one."""
    move = ReferenceLimits((0.5, 0.5, 5.0), (1.0, 1.0, 12.0), (4.0, 4.0, 240.0))
    plan = HoistPlan(PARAMS, load=(0.0, 0.0, -0.5), move=move, smoothing_s=0.1)
    plan.set_target(0.0, (0.0, 0.0, -1.8))
    # the same move as first planned, on the same reference, checks left out
    box = Limits(workspace_min=(-1.0, -1.0, -2.0), workspace_max=(1.0, 1.0, -0.3))
    hard = Reference(move, box, (0.0, 0.0, -0.5), smoothing_s=0.1)
    hard.set_target(0.0, (0.0, 0.0, -1.8))
    times = fine_times(plan)
    # straight down: the tension is m_s (g + a_z), below its floor where a_z < −0.8 g
    hard_drop = hard.samples_at(times).acceleration[:, 2].min()
    assert hard_drop < -(1 - MIN_TENSION_FRACTION) * PARAMS.g
    assert hard.end_time() < plan.end_time()
    assert_checks_hold(plan, HoistLimits(), times)
    assert_at_rest_at(plan, (0.0, 0.0, -1.8))


# -- refusals ------------------------------------------------------------------------------
def assert_refused_unchanged(plan: HoistPlan, t: float, target, match: str):
    """set_target(t, target) raises TargetError matching ``match`` and the plan is as it
    was: its target, its end and its values everywhere."""
    times = np.linspace(0.0, plan.end_time() + 1.0, 400)
    before = plan_values(plan, times), plan.target, plan.end_time()
    with pytest.raises(TargetError, match=match):
        plan.set_target(t, target)
    np.testing.assert_array_equal(plan_values(plan, times), before[0])
    np.testing.assert_array_equal(plan.target, before[1])
    assert plan.end_time() == before[2]


@settings(max_examples=20)
@given(
    xy=st.tuples(coordinate, coordinate),
    z=st.one_of(st.floats(-10.0, -2.001), st.floats(-0.299, 1.0)),
    when=st.floats(0.0, 1.0),
)
def test_a_target_needing_rope_beyond_the_winch_s_range_is_refused_up_front(xy, z, when):
    plan = HoistPlan(PARAMS, load=(0.0, 0.0, -1.0))
    plan.set_target(0.0, (0.5, 0.5, -1.5))
    assert_refused_unchanged(
        plan,
        when * plan.end_time(),
        (*xy, z),
        r"target z = .* m: at rest the rope would be L = −z = .* m, outside the winch's "
        r"range \[0\.3, 2\] m",
    )


def test_a_trolley_force_limit_no_gentler_path_keeps_is_refused_naming_the_check():
    """0.5 N cannot move 11 kg at even 1/16 of 1 m/s²: after a lift (no trolley force) the
    travel is refused, at the limits asked for and at the gentlest."""
    limits = HoistLimits(trolley_force_max=0.5)
    plan = HoistPlan(PARAMS, limits, load=(0.0, 0.0, -1.5), smoothing_s=0.5)
    plan.set_target(0.0, (0.0, 0.0, -1.0))
    force = r"trolley force \|F_x\| = [\d.]+ N at t = [\d.]+ s is above trolley_force_max = 0\.5 N"
    assert_refused_unchanged(
        plan,
        plan.end_time() + 0.5,
        (1.0, 0.0, -1.0),
        rf"breaks a limit: {force}; and at 1/16 of the acceleration and jerk still: {force}",
    )
    assert_at_rest_at(plan, (0.0, 0.0, -1.0))


def test_a_winch_force_limit_no_gentler_path_keeps_is_refused_naming_the_check():
    """1 % over the load's weight: even 1/16 of the lift's acceleration needs more."""
    limits = HoistLimits(winch_force_max=1.01 * WEIGHT)
    plan = HoistPlan(PARAMS, limits, load=(0.0, 0.0, -1.5))
    assert_refused_unchanged(
        plan,
        0.0,
        (0.0, 0.0, -1.0),
        r"still: winch force \|F_w\| = [\d.]+ N at t = [\d.]+ s is above "
        r"winch_force_max = 9\.908 N$",
    )


def test_a_lowering_faster_than_the_rope_follows_at_any_gentleness_is_refused():
    """140 m/s² allowed downwards: at 1/16 still 8.75, beyond the 0.8 g the tension floor
    leaves. Then a harder one still, whose gentlest path falls faster than g."""
    for a_z, match in [
        (
            140.0,
            r"rope tension T = [\d.]+ N at t = [\d.]+ s is below "
            r"MIN_TENSION_FRACTION·m_s·g = 1\.962 N",
        ),
        (200.0, r"a_z = -[\d.]+ m/s² is not above −g = -9\.81 m/s²: it would fall freely"),
    ]:
        move = ReferenceLimits((0.5, 0.5, 10.0), (1.0, 1.0, a_z), (4.0, 4.0, 40.0 * a_z))
        plan = HoistPlan(PARAMS, load=(0.0, 0.0, -0.4), move=move, smoothing_s=0.1)
        assert_refused_unchanged(plan, 0.0, (0.0, 0.0, -1.9), match)


def test_bad_starts_targets_and_limits_are_refused_naming_them():
    with pytest.raises(TargetError, match=r"start z = -2\.5 m: .* outside the winch's range"):
        HoistPlan(PARAMS, load=(0.0, 0.0, -2.5))
    plan = HoistPlan(PARAMS)
    for bad in [(0.0, np.nan, -1.0), (1.0, 2.0), "here"]:
        with pytest.raises(TargetError, match="target must be 3 finite numbers"):
            plan.set_target(0.0, bad)
    with pytest.raises(SettingsError) as caught:
        HoistPlan(PARAMS, HoistLimits(winch_force_max=9.0))
    assert caught.value.field == "winch_force_max"
    assert "weight m_s·g = 9.81 N" in str(caught.value)
    for field in ("trolley_force_max", "winch_force_max"):
        for value in (0.0, -1.0, np.inf, np.nan, "1"):
            with pytest.raises(SettingsError) as caught:
                HoistLimits(**{field: value})
            assert caught.value.field == field


# -- open loop on the nonlinear crane --------------------------------------------------------
#: RK4 step, s.
STEP = 1e-3
#: The bound on the open-loop run's deviation from the plan, m and m/s, over the move and
#: 2 s on. The flat map's inputs carry the crane along the plan exactly; what the run adds
#: is RK4's error where the plan's force changes its rate abruptly (where the averaged snap
#: starts or stops ramping, a few dozen times a move): about h² in the velocities each,
#: scattered by where the kink falls in its step, which the trolley's and the winch's
#: double integrators carry on (growing with the run's length) and the undamped sway
#: keeps. Measured over this 6.3 s run at h = 1 ms: 4.6e-6 at most, the sway after the
#: move 6.6e-7 m. 1e-4 leaves 20× for other machines, and is far below what a model error
#: leaves open loop: a plan for a 10 % heavier trolley or winch than the crane's leaves
#: 1.4 mm and 6.3 mm of sway, one for a 1 % heavier load 3.5 cm (and 0.74 m of rope run
#: out: the winch then holds the wrong weight).
OPEN_LOOP_TOL = 1e-4


def rk4_run(x0: np.ndarray, inputs: np.ndarray, h: float, params: HoistParams) -> np.ndarray:
    """RK4 of the crane's dynamics (hoist_functions, the equations HoistPlant wraps) from
    x0 (10,) under inputs (2n + 1, 3) N sampled every h/2 (each step reads its start, its
    midpoint and its end); the states after each step (n, 10)."""
    f = hoist_functions().dynamics
    p = params.as_vector()
    x, u0, um, u1 = (ca.SX.sym(name, n) for name, n in (("x", NX), ("u0", 3), ("um", 3), ("u1", 3)))
    k1 = f(x, u0, [0, 0, 0], p)
    k2 = f(x + h / 2 * k1, um, [0, 0, 0], p)
    k3 = f(x + h / 2 * k2, um, [0, 0, 0], p)
    k4 = f(x + h * k3, u1, [0, 0, 0], p)
    step = ca.Function("rk4", [x, u0, um, u1], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    n = (len(inputs) - 1) // 2
    run = step.mapaccum(n)(x0, inputs[0:-1:2].T, inputs[1::2].T, inputs[2::2].T)
    return np.array(run).T


def test_lifting_while_travelling_open_loop_brings_the_load_in_still():
    """2 m of rope hauled in to 0.8 m while the load travels 1.1 m: the planned inputs alone,
    on the nonlinear crane, follow the plan and leave the load hanging still."""
    plan = HoistPlan(PARAMS, load=(0.0, 0.0, -2.0))
    plan.set_target(0.0, (1.0, 0.5, -0.8))
    end = plan.end_time()
    n = int(np.ceil((end + 2.0) / STEP))
    states, inputs, _ = plan.samples_at(STEP / 2 * np.arange(2 * n + 1))
    run = rk4_run(states[0], inputs, STEP, PARAMS)
    planned = states[2::2]

    assert np.ptp(planned[:, 2]) == pytest.approx(1.2)  # the rope: 2 m to 0.8 m
    assert np.abs(planned[:, 6:8]).max() > 0.05  # the load swung on the way
    deviation = np.abs(run - planned).max(axis=1)
    assert deviation.max() < OPEN_LOOP_TOL, deviation.max()
    after = np.arange(n) * STEP + STEP >= end
    sway = np.hypot(run[after, 6], run[after, 7])
    assert sway.max() < OPEN_LOOP_TOL, sway.max()
    load = run[-1, :2] + run[-1, 6:8]
    np.testing.assert_allclose(load, [1.0, 0.5], atol=OPEN_LOOP_TOL)
    assert run[-1, 2] == pytest.approx(0.8, abs=OPEN_LOOP_TOL)
