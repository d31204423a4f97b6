"""The controller library against the nonlinear simulator library (issue 4's criteria)."""

from __future__ import annotations

import numpy as np

from antisway.closed_loop import run_loop, tilted_state
from controller import Reference
from model import POS, VEL
from tests.helpers import config

TARGET = [0.5, 0.0, 0.0]


def test_inverted_move_from_tilt_meets_the_criteria(inverted):
    trace = run_loop(inverted, TARGET, duration=3.5, x0=tilted_state(inverted, 5.0))
    lim = inverted.controller.limits
    assert trace.sway_deg.max() <= lim.sway_deg
    assert np.all(trace.u >= np.array(lim.force_min) - 1e-9)
    assert np.all(trace.u <= np.array(lim.force_max) + 1e-9)
    after = trace.t >= trace.reference_end + 1.5
    assert after.any()
    err = np.linalg.norm(trace.x[after, :3] - TARGET, axis=1)
    assert err.max() < 0.01, err.max()
    assert trace.sway_deg[after].max() < 0.5
    assert trace.laws.count("mpc") / len(trace.laws) > 0.95


def test_inverted_diagonal_move_in_3d(inverted):
    target = [0.3, -0.4, 0.2]
    trace = run_loop(inverted, target, duration=3.5)
    after = trace.t >= trace.reference_end + 1.5
    assert np.linalg.norm(trace.final[POS] - target) < 0.01
    assert trace.sway_deg[after].max() < 0.5
    assert trace.sway_deg.max() <= inverted.controller.limits.sway_deg


def _stiff_pd(cfg):
    """Ruckig reference plus a stiff PD on the end-effector that ignores the sway."""
    m = cfg.plant.total_mass
    wn, zeta = 8.0, 1.0

    def law(t, x, ctl):
        p, v, a = ctl.reference.at(t)
        u = m * (a + wn**2 * (p - x[POS]) + 2 * zeta * wn * (v - x[VEL]))
        u[2] += m * cfg.plant.g
        return np.clip(u, cfg.controller.limits.force_min, cfg.controller.limits.force_max)

    return law


def test_hanging_residual_sway_ten_times_below_a_stiff_pd(hanging):
    mpc = run_loop(hanging, TARGET, duration=6.0)
    pd = run_loop(hanging, TARGET, duration=6.0, law=_stiff_pd(hanging))
    after_mpc = mpc.t >= mpc.reference_end
    after_pd = pd.t >= pd.reference_end
    residual_mpc = mpc.sway_deg[after_mpc].max()
    residual_pd = pd.sway_deg[after_pd].max()
    assert residual_pd > 0.3  # the PD really leaves the load swinging
    assert residual_mpc * 10 <= residual_pd, (residual_mpc, residual_pd)
    assert np.linalg.norm(mpc.final[POS] - TARGET) < 0.01


def test_a_move_needing_more_than_the_force_limit_is_reached_later_within_it():
    # The crane: as configured, this move would need m·a = 15 kg · 4 m/s² = 60 N, three
    # times the limit. (The inverted pole with a force limit this tight is the known
    # weak spot: see docs/controller.md's known limits.)
    overrides = [
        "controller.reference.acceleration=[4, 4, 4]",
        "controller.reference.jerk=[20, 20, 20]",
        "controller.limits.force_min=[-20, -20, 0]",
        "controller.limits.force_max=[20, 20, 250]",
    ]
    cfg = config("hanging.yaml", overrides)
    unshaped = Reference(cfg.controller.reference, cfg.controller.limits, np.zeros(3))
    asked = unshaped.set_target(0.0, TARGET)
    trace = run_loop(cfg, TARGET, duration=10.0)
    assert trace.u[:, 0].max() <= 20.0 + 1e-9 and trace.u[:, 0].min() >= -20.0 - 1e-9
    assert trace.reference_end > asked  # the shaped reference arrives later than asked
    after = trace.t >= trace.reference_end + 3.0
    assert np.linalg.norm(trace.x[after, :3] - TARGET, axis=1).max() < 0.01
    assert trace.sway_deg.max() <= cfg.controller.limits.sway_deg


#: Documented in docs/design-departures.md: the sway limit holds within this margin,
#: degrees (octagon approximation, soft constraints on every soft_stride-th stage,
#: linear model).
SWAY_TOLERANCE_DEG = 0.5


def test_a_sway_limit_tighter_than_the_free_plan_is_respected(inverted):
    free = run_loop(inverted, TARGET, duration=3.0)
    peak = free.sway_deg.max()
    tight_deg = round(0.7 * peak, 1)
    tight = config("default.yaml", [f"controller.limits.sway_deg={tight_deg}"])
    trace = run_loop(tight, TARGET, duration=4.0)
    assert trace.sway_deg.max() <= tight_deg + SWAY_TOLERANCE_DEG, (
        peak,
        tight_deg,
        trace.sway_deg.max(),
    )
    assert np.linalg.norm(trace.final[POS] - TARGET) < 0.01
