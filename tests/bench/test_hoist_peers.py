"""The hoisting crane's peers (bench/hoist_laws.py) and their runner (bench/hoist_peers.py),
in closed loops with the nonlinear hoisting crane (RK4 of model/hoist.py, no mocks).

* The IPOPT NMPC keeps its constraints on the truth over short moves where they bind: the
  force box (its own first input, before the clip), the rope length range and the
  tension floor. The truth is the model here, so the tension at each sample is the
  constraint's value at the first stage.
* ZVD at a constant rope length leaves no residual sway (it is exact there); with the
  length halving during the move it leaves a measurable one (designed for the start
  length, the textbook failure).
* The runner's metrics on a hand-made trajectory whose answers are known.

Arrays: states (n, 10) [x_T, y_T, L, ẋ_T, ẏ_T, L̇, x_AB, y_AB, ẋ_AB, ẏ_AB], forces (n, 3)
[F_x, F_y, F_w] N. The NMPC runs with a short horizon (10 × 0.1 s) to keep the tests fast.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from bench.hoist_laws import LENGTH, HoistNMPC, HoistZVD, force_box
from bench.hoist_peers import (
    CRANE,
    DT,
    HoistTrace,
    Scenario,
    measure,
    plain_duration,
    run,
    sim_plant,
    slack_runs,
    sway_period,
)
from controller.hoist_plan import DEFAULT_MOVE, HoistLimits
from controller.settings import ReferenceLimits
from model import NX, POS, SWAY, DomainError

G = CRANE.g
#: The NMPC's short horizon in these tests: intervals and their length, s.
TEST_INTERVALS, TEST_INTERVAL_S = 8, 0.1
#: How far a sample may pass a stage constraint, in its unit: IPOPT's tolerances
#: (constraint violation 1e-4, bound relaxation 1e-8 relative).
SOLVER_TOL = 1e-3
#: How far the truth's rope may pass a length bound between the shooting nodes, m: the
#: bound holds at the nodes, 0.1 s apart here; a rope arriving at 1 m/s at the bound
#: passes it in between (measured: 1.2 mm on the fast lowering, 0.6 mm on the lift).
BETWEEN_NODES_M = 3e-3


def nmpc_run(params, limits, scenario, duration, move=DEFAULT_MOVE):
    """The NMPC on the truth = its model for ``duration`` s; returns (law, trace)."""
    law = HoistNMPC(
        params,
        limits,
        scenario.start,
        DT,
        move=move,
        intervals=TEST_INTERVALS,
        interval=TEST_INTERVAL_S,
    )
    return law, run(law, scenario, params, until=duration)


def test_nmpc_keeps_the_force_box_and_the_shortest_rope_where_they_bind():
    # A lift to the winch's shortest rope while travelling, with forces below what the
    # plain path asks for ((m_t+m_s)·1 m/s² = 11 N on the trolley, (m_w+m_s)·1 m/s² + m_s g
    # = 11.8 N on the winch).
    params = replace(CRANE, length_min=0.7, length_max=1.2)
    limits = HoistLimits(trolley_force_max=3.0, winch_force_max=11.0)
    scenario = Scenario("lift to the shortest rope", (0.0, 0.0, -1.0), ((0.2, 0.0, -0.7),))
    law, trace = nmpc_run(params, limits, scenario, 1.6)
    low, high = force_box(limits)
    at_limit = np.isclose(trace.u, low, atol=1e-3) | np.isclose(trace.u, high, atol=1e-3)
    print(
        f"\nNMPC lift: steps at a force limit {at_limit.sum(axis=0)}, L min "
        f"{trace.x[:, LENGTH].min():.5f} m, tension min {trace.tension.min():.3f} N, "
        f"failures {law.failures}, iterations median {np.median(law.iterations)}"
    )
    assert at_limit[:, 0].sum() >= 5 and at_limit[:, 2].sum() >= 5  # both bind
    assert law.force_excess < 1e-6  # IPOPT's own first input, before the clip
    assert np.all(trace.u >= low) and np.all(trace.u <= high)
    assert trace.x[:, LENGTH].min() >= params.length_min - BETWEEN_NODES_M
    assert trace.tension.min() >= law.tension_min - SOLVER_TOL
    assert law.failures == 0


def test_nmpc_keeps_the_tension_floor_and_the_longest_rope_on_a_fast_lowering():
    # The plain path lowers at 9 m/s²: on the rope that leaves 0.08 of the load's weight,
    # below the floor's 0.2, so the floor binds; the move ends on the longest rope.
    params = replace(CRANE, length_min=0.5, length_max=1.0)
    move = ReferenceLimits(
        velocity=(0.5, 0.5, 2.0), acceleration=(1.0, 1.0, 9.0), jerk=(4.0, 4.0, 300.0)
    )
    scenario = Scenario("drop", (0.0, 0.0, -0.6), ((0.0, 0.0, -1.0),))
    law, trace = nmpc_run(params, HoistLimits(), scenario, 1.0, move=move)
    print(
        f"\nNMPC lowering: tension min {trace.tension.min():.4f} N (floor "
        f"{law.tension_min:.4f} N), L max {trace.x[:, LENGTH].max():.5f} m, "
        f"failures {law.failures}"
    )
    assert trace.tension.min() >= law.tension_min - SOLVER_TOL
    assert trace.tension.min() <= 1.05 * law.tension_min  # it binds
    assert trace.x[:, LENGTH].max() <= params.length_max + BETWEEN_NODES_M
    assert law.force_excess < 1e-6
    assert law.failures == 0


def zvd_residual(start, target, mass_factor=1.0) -> float:
    scenario = Scenario("zvd", start, (target,))
    truth = replace(CRANE, m_s=mass_factor * CRANE.m_s)
    trace = run(HoistZVD(CRANE, HoistLimits(), start), scenario, truth)
    return measure(trace, target, plain_duration(CRANE, scenario), G).residual_deg


def test_zvd_is_exact_at_a_constant_length_and_misses_when_the_length_halves():
    constant = zvd_residual((0.0, 0.0, -1.6), (0.5, 0.0, -1.6))
    halving = zvd_residual((0.0, 0.0, -1.6), (0.5, 0.0, -0.8))
    print(f"\nZVD residual: constant length {constant:.5f}°, halving {halving:.3f}°")
    # Measured: 3e-4° (the servo's lag and the pendulum's nonlinearity) and 1.97°.
    assert constant < 0.005
    assert halving > 0.5 and halving > 100 * constant


def test_zvd_stays_exact_at_a_constant_length_with_the_load_30_percent_heavy():
    # Its servos feed the model's weight forward; the rope stretches by Δm·g/k_p only.
    assert zvd_residual((0.0, 0.0, -1.6), (0.5, 0.0, -1.6), mass_factor=1.3) < 0.005


def test_the_truths_step_holds_a_hanging_load_at_rest():
    x = np.zeros(NX)
    x[LENGTH] = 1.5
    step = sim_plant(CRANE, x)
    for _ in range(10):
        x_next = step(x, [0.0, 0.0, -CRANE.m_s * G])
    np.testing.assert_allclose(x_next, x, rtol=0, atol=1e-12)


def test_the_truths_slack_rope_ends_the_run_with_the_sims_reason():
    x = np.zeros(NX)
    x[LENGTH] = 1.5
    step = sim_plant(CRANE, x)
    with pytest.raises(DomainError, match="slack_rope"):
        step(x, [0.0, 0.0, 40.0])  # the winch pays out harder than the load can fall


# -- the metrics on a hand-made trajectory -----------------------------------------------
SAMPLE_S = 0.01
TARGET = (1.0, 0.0, -1.0)
PLAIN_S = 4.0


def hand_made(sway_after_deg=0.05, fault=None) -> HoistTrace:
    """10 s: the rope shortens from 2 m to 1 m over the first 3 s; the load reaches the
    target at 4 s; the sway is 2° at 1 s, 1° until 5 s, then ``sway_after_deg``; two slack
    runs of tension; the law's reference ends at 6 s. Steps of 1..n µs."""
    t = SAMPLE_S * np.arange(1001)
    length = np.interp(t, [0.0, 3.0], [2.0, 1.0])
    angle = np.where(t < 5.0 - 1e-9, 1.0, sway_after_deg)
    angle[100] = 2.0
    x = np.zeros((t.size, NX))
    x[:, LENGTH] = length
    x[:, SWAY.start] = length * np.sin(np.radians(angle))  # the load out along x
    load_x = np.interp(t, [0.0, 4.0], [0.0, TARGET[0]])
    x[:, POS.start] = load_x - x[:, SWAY.start]  # the trolley behind it
    tension = np.full(t.size, 9.81)
    tension[[200, 201, 202, 600]] = [-0.1, 0.0, -2.0, -1.0]
    return HoistTrace(
        t=t,
        x=x,
        u=np.zeros((t.size, 3)),
        tension=tension,
        step_s=1e-6 * np.arange(1, t.size + 1),
        step_cpu_s=0.5e-6 * np.arange(1, t.size + 1),
        reference_end=6.0,
        fault=fault,
    )


def test_metrics_of_a_hand_made_trajectory():
    trace = hand_made()
    m = measure(trace, TARGET, PLAIN_S, G)
    assert m.settle_ratio == pytest.approx(5.0 / PLAIN_S)  # at the target from 4 s, calm from 5
    assert m.residual_deg == pytest.approx(0.05)  # from 6.5 s on
    assert m.peak_deg == pytest.approx(2.0)
    assert (m.length_min, m.length_max) == (pytest.approx(1.0), pytest.approx(2.0))
    assert m.slack == 2
    steps = np.arange(1, trace.t.size + 1)
    assert m.step_median_us == pytest.approx(np.median(steps))
    assert m.step_p99_us == pytest.approx(np.percentile(steps, 99))
    assert m.cpu_median_us == pytest.approx(0.5 * np.median(steps))
    assert m.cpu_p99_us == pytest.approx(0.5 * np.percentile(steps, 99))
    assert m.fault is None


def test_a_run_still_swinging_or_faulted_is_not_settled():
    swinging = measure(hand_made(sway_after_deg=0.2), TARGET, PLAIN_S, G)
    assert math.isinf(swinging.settle_ratio)
    assert swinging.residual_deg == pytest.approx(0.2)
    faulted = measure(hand_made(fault="at t = 10 s: the rope is horizontal"), TARGET, PLAIN_S, G)
    assert math.isinf(faulted.settle_ratio) and faulted.fault.startswith("at t = 10 s")


def test_settling_needs_a_sway_period_before_the_run_ends():
    trace = hand_made()
    period = sway_period(1.0, G)  # 2.0 s at the target's 1 m of rope
    keep = trace.t <= 5.0 + 0.9 * period
    short = replace(
        trace,
        **{f: getattr(trace, f)[keep] for f in ("t", "x", "u", "tension", "step_s", "step_cpu_s")},
    )
    assert math.isinf(measure(short, TARGET, PLAIN_S, G).settle_ratio)


@pytest.mark.parametrize(
    ("tension", "runs"),
    [([1.0, 1.0], 0), ([-1.0, 1.0, 0.0, 0.0, 1.0], 2), ([0.0], 1), ([], 0)],
)
def test_slack_runs(tension, runs):
    assert slack_runs(tension) == runs
