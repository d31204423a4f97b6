"""The closed-loop runner (antisway.closed_loop) and the metrics (antisway.metrics)."""

from __future__ import annotations

import numpy as np
import pytest

from antisway.closed_loop import ClosedLoopFault, Target, run_loop, tilted_state
from antisway.metrics import peak_force, residual_sway, settle_time
from model import NX, POS, Plant, sway_deg
from tests.helpers import config

CASES = {"inverted": ("default.yaml", 3.0), "crane": ("hanging.yaml", 6.0)}


@pytest.mark.parametrize("case", CASES)
def test_a_short_move_reaches_its_target_and_the_trace_has_a_row_per_step(case):
    name, duration = CASES[case]
    cfg = config(name)
    target = (0.3, 0.0, 0.0)
    trace = run_loop(cfg, target, duration)
    n = round(duration / cfg.controller.dt)
    assert trace.t.shape == (n,) and trace.x.shape == (n, 10) and trace.u.shape == (n, 3)
    assert len(trace.laws) == n and trace.fault is None
    np.testing.assert_allclose(np.diff(trace.t), cfg.controller.dt)
    assert trace.laws.count("mpc") > 0.95 * n
    # 0 iterations: no row could bind and OSQP was not called (its run time is then 0)
    assert np.all(trace.iterations >= 0) and np.all(np.isfinite(trace.solve_time_us))
    assert np.all(trace.solve_time_us[trace.iterations == 0] == 0.0)
    assert np.all(trace.step_ns > 0) and np.all(trace.sim_ns > 0)
    assert 0 < trace.reference_end < duration
    assert np.linalg.norm(trace.final[:3] - target) < 0.01
    np.testing.assert_array_equal(trace.x[0], np.zeros(NX))  # from rest at the origin


def test_a_timed_retarget_mid_move_is_set_at_its_step():
    cfg = config("default.yaml")
    seen = []
    trace = run_loop(
        cfg,
        [(0.0, (0.5, 0.0, 0.0)), Target(0.3, (0.8, 0.0, 0.0))],
        3.5,
        on_step=lambda k, ctl: seen.append((k, ctl.reference.target[0])),
    )
    k = round(0.3 / cfg.controller.dt)
    assert seen[k - 1][1] == 0.5 and seen[k][1] == 0.8  # set before the step at t = 0.3 s
    assert trace.reference_end > 0.3 + 0.5  # replanned then, to the farther target
    assert np.linalg.norm(trace.final[:3] - (0.8, 0.0, 0.0)) < 0.01


def test_measured_state_hooks_and_a_law_override():
    cfg = config("default.yaml", ["sensors.position.std=0.001"])
    after = []
    trace = run_loop(
        cfg,
        (0.0, 0.0, 0.0),
        0.1,
        after_step=lambda k, t, ctl: after.append((k, t, ctl.stats.t, ctl.estimate)),
        law=lambda t, x, ctl: np.array([1.0, 0.0, cfg.plant.total_mass * cfg.plant.g]),
    )
    estimates = np.array([a[3] for a in after])  # what the noisy encoder let it see
    assert np.abs(estimates[:, POS] - trace.x[:, POS]).max() > 1e-4
    assert [a[0] for a in after] == list(range(20))
    assert all(t == stats_t for _, t, stats_t, _ in after)  # after each step, its time
    np.testing.assert_array_equal(trace.u[:, 0], 1.0)
    assert trace.x[-1, 3] > 0  # the override's force moved the end-effector


def test_a_fall_raises_or_ends_the_run_when_allowed():
    cfg = config("default.yaml")
    hold_still = lambda t, x, ctl: np.array([0.0, 0.0, cfg.plant.total_mass * cfg.plant.g])  # noqa: E731
    x0 = tilted_state(cfg, 5.0)
    with pytest.raises(ClosedLoopFault, match="fault_angle_deg"):
        run_loop(cfg, (0.0, 0.0, 0.0), 3.0, x0=x0, law=hold_still)
    trace = run_loop(cfg, (0.0, 0.0, 0.0), 3.0, x0=x0, law=hold_still, allow_fault=True)
    assert trace.fault.kind == "fall" and trace.t[-1] < 2.0 and len(trace.laws) == len(trace.t)


# -- metrics ----------------------------------------------------------------------------
def test_sway_deg_is_the_plants_sway_angle_vectorised():
    cfg = config("hanging.yaml")
    rng = np.random.default_rng(1)
    states = rng.uniform(-0.5, 0.5, (20, 10))
    expected = [np.degrees(Plant(cfg.plant).sway_angle(x)) for x in states]
    np.testing.assert_allclose(sway_deg(states, cfg.plant.l), expected, rtol=1e-12)
    assert sway_deg(states[0], cfg.plant.l).shape == ()
    assert sway_deg(np.r_[np.zeros(6), 2.0, 0.0, 0.0, 0.0], 1.0) == 90.0  # clipped, no NaN


def _synthetic(n=1001, dt=0.01):
    """A move to x = 1 m that enters the 1 cm band at 4 s, and a sway that decays below
    0.1° at 6 s."""
    t = dt * np.arange(n)
    position = np.zeros((n, 3))
    position[:, 0] = np.where(t < 4.0, t / 4.0 * 0.95, 1.0)
    sway = np.where(t < 6.0, 2.0, 0.05)
    return t, position, sway


def test_settle_time_is_when_the_run_stays_in_the_band_to_its_end():
    t, position, sway = _synthetic()
    assert settle_time(t, position, sway, (1.0, 0.0, 0.0)) == pytest.approx(6.0)
    assert settle_time(t, position, sway, (1.0, 0.0, 0.0), t_from=1.0) == pytest.approx(5.0)
    assert settle_time(t, position, sway, (1.0, 0.0, 0.0), sway_tol_deg=3.0) == pytest.approx(4.0)
    assert settle_time(t, position, sway, (0.5, 0.0, 0.0)) is None  # never near 0.5 m
    sway[-1] = 0.2  # out of the band at the last sample: not settled
    assert settle_time(t, position, sway, (1.0, 0.0, 0.0)) is None


def test_settle_time_needs_the_hold():
    t, position, sway = _synthetic()
    target = (1.0, 0.0, 0.0)
    assert settle_time(t, position, sway, target, hold_s=4.0) == pytest.approx(6.0)
    assert settle_time(t, position, sway, target, hold_s=4.5) is None  # only 4 s to the end


def test_residual_sway_is_the_peak_from_then_on():
    t = 0.01 * np.arange(501)
    sway = 1.0 * np.exp(-t) * np.abs(np.sin(3 * t))
    assert residual_sway(t, sway, 2.0) == pytest.approx(sway[t >= 2.0 - 1e-9].max())
    assert residual_sway(t, sway, 2.0) > sway[200]  # not the value at that instant
    assert np.isnan(residual_sway(t, sway, 10.0))


def test_peak_force_per_axis():
    u = np.array([[1.0, -5.0, 100.0], [-3.0, 2.0, 90.0]])
    np.testing.assert_array_equal(peak_force(u), [3.0, 5.0, 100.0])
