"""The nonlinear-MPC peer (bench/nmpc.py): CasADi's Opti and IPOPT on the nonlinear plant,
in the real closed loop with the nonlinear simulator (no mocks).

* On the crane (perfect sensors, deterministic), a 0.5 m move along x from rest with
  the x force limited to ±LIMIT_N, which binds: the forces stay inside the box, the
  trolley still arrives within 1 cm, later, the sway left two seconds after the
  reference ends is small, and IPOPT solves every step. (Without the limit ``make bench``
  runs it: bench/quality.py's NMPC rows.)
* The model it predicts with is the plant: one shooting interval (one RK4 step of
  0.05 s) from a random state matches the simulator's step to RK4's accuracy there.

The closed loops re-solve the NLP every 20 ms period (a solve takes ~0.1 s of wall time
here, 0.15 s in the suite): the one run is kept to a few seconds of sim time.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from antisway.closed_loop import run_loop
from antisway.metrics import residual_sway, spread
from bench.nmpc import INTERVAL_S, NMPCPeer, rk4_step
from bench.shaping import reference_duration
from model import POS
from sim import Simulator
from tests.helpers import config

TARGET = (0.5, 0.0, 0.0)  # m
PERFECT = "sensors.preset=perfect"
#: The residual sway is the peak from this long after the reference ends, s, ...
RESIDUAL_AFTER_S = 2.0
#: ... over this long (more than half the sway period: |sway| peaks twice per period).
RESIDUAL_WINDOW_S = 1.2
#: The x force limit of the constrained move, N: the nominal move peaks at 26 N, and the
#: reference's 0.5 m/s² alone takes 7.5 N.
LIMIT_N = 6.0


def crane(*overrides):
    return config("hanging.yaml", [PERFECT, *overrides])


def first_within(trace, tol=0.01) -> float:
    """When the end-effector is within ``tol`` m of the target from then on, s."""
    error = np.linalg.norm(trace.x[:, POS] - np.asarray(TARGET), axis=1)
    outside = np.flatnonzero(error > tol)
    return float(trace.t[outside[-1] + 1]) if len(outside) else 0.0


def in_box(u, cfg) -> bool:
    lim = cfg.controller.limits
    return bool(np.all(u >= np.asarray(lim.force_min)) and np.all(u <= np.asarray(lim.force_max)))


def test_a_crane_move_under_a_binding_force_limit_arrives_without_residual_sway():
    """One closed loop (each re-solves the NLP 50 times a second, ~0.15 s a solve: one
    run, not two): with the x force limited to ±LIMIT_N, which binds, every force stays
    inside the box, the trolley arrives later than the reference it cannot follow, and
    the sway left two seconds after the reference ends is small."""
    cfg = crane(
        f"controller.limits.force_min=[{-LIMIT_N}, -60.0, 0.0]",
        f"controller.limits.force_max=[{LIMIT_N}, 60.0, 250.0]",
    )
    end = reference_duration(cfg, TARGET)  # 2.67 s (the reference's own limits follow)
    peer = NMPCPeer(cfg)
    trace = run_loop(cfg, TARGET, end + RESIDUAL_AFTER_S + RESIDUAL_WINDOW_S, controller=peer)
    steps = len(trace.t)
    assert trace.fault is None
    assert len(peer.solve_s) == len(peer.iterations) == steps
    ux = trace.u[:, 0]
    at_limit = int(np.sum(np.abs(ux) >= LIMIT_N - 1e-6))
    arrival = first_within(trace)
    error = np.linalg.norm(trace.final[POS] - np.asarray(TARGET))
    residual = residual_sway(trace.t, trace.sway_deg, trace.reference_end + RESIDUAL_AFTER_S)
    solve = spread(peer.solve_s)
    print(
        f"\nNMPC crane move at ±{LIMIT_N} N: {at_limit} steps at the limit, error "
        f"{1e3 * error:.3f} mm, within 1 cm from {arrival:.2f} s (reference {end:.2f} s), "
        f"residual {residual:.3f}°, peak sway {trace.sway_deg.max():.2f}°, solve median "
        f"{1e3 * solve.median:.1f} ms, p99 {1e3 * solve.p99:.1f} ms, iterations "
        f"{spread(peer.iterations)}, failures {peer.failures}"
    )
    # Measured: 31 steps at the limit, within 1 cm from 3.36 s (reference 2.67 s), 0.14 mm
    # off at the end, residual 0.030° from 2 s after the reference ends (0.17° from 1 s
    # after), no failure (Solve_Succeeded every step, 6 iterations median).
    assert at_limit >= 10  # it binds
    assert in_box(trace.u, cfg)
    assert peer.force_excess < 1e-6  # N, IPOPT's own first input, before the clip
    assert error < 0.01
    # Later than the reference it cannot follow (0.5 m/s² of 15 kg is 7.5 N).
    assert arrival > trace.reference_end + 0.5
    assert residual < 0.2
    assert peer.failures <= 2


def test_one_shooting_interval_is_the_simulators_step():
    cfg = crane()
    rng = np.random.default_rng(7)
    sway = cfg.plant.l * math.sin(math.radians(8.0))
    F = NMPCPeer(cfg).discrete
    half_steps = rk4_step(cfg.plant.configuration, INTERVAL_S, substeps=2)
    p = cfg.plant.as_vector()

    def F_half(x, u):
        return half_steps(x, u, p)

    for _ in range(5):
        x = np.r_[
            rng.uniform(-0.5, 0.5, 3),
            rng.uniform(-0.5, 0.5, 3),
            rng.uniform(-sway, sway, 2),
            rng.uniform(-0.3, 0.3, 2),
        ]
        u = np.r_[rng.uniform(-60, 60, 2), rng.uniform(100, 200)]
        sim = Simulator(cfg.truth, replace(cfg.rig_sim, initial_state=tuple(x)), INTERVAL_S)
        sim.step(u)  # 10 RK4 substeps of 5 ms: 10^4 times closer than one step of 0.05 s
        error = np.abs(np.asarray(F(x, u)).ravel() - sim.state).max()
        error_half = np.abs(np.asarray(F_half(x, u)).ravel() - sim.state).max()
        # Measured: 2e-6 .. 9e-6 (m, m/s) over the five states, RK4's local error at
        # ω·h = 0.19 with these speeds and forces.
        assert error < 3e-5
        # What is left is RK4's error of the same model, not a model mismatch: fourth
        # order, two half steps are 2·2^-5 = 1/16 as far off (measured: 16.3 each time).
        assert 12 < error / error_half < 21


def test_a_failed_solve_applies_the_last_plans_next_input():
    cfg = crane()
    peer = NMPCPeer(cfg)
    peer.set_target(TARGET)
    rest = np.zeros(10)
    peer.step(0.0, rest)
    plan = np.array(peer.opti.value(peer._U)).reshape(3, -1)
    # The load 14° out (beyond the 10° bound) and swinging further out: no plan can bring
    # it inside the bound by the next stage, 50 ms on.
    out = rest.copy()
    out[6], out[8] = 0.25, 0.5
    t = 0.06  # 1.2 intervals after the plan: its second input holds now
    u = peer.step(t, out)
    assert peer.statuses[-1] not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert peer.failures == 1
    np.testing.assert_allclose(u, plan[:, 1], rtol=0, atol=1e-9)
    peer.step(0.08, rest)  # feasible again: solved, from the last good plan's warm start
    assert peer.statuses[-1] == "Solve_Succeeded" and peer.failures == 1
