"""The forces a step plans ahead of its own (``forces_ahead``, carried as
``Command.ahead``): what a rig plays over the periods no fresh command reaches in time.

Checked against what the controller itself computes when those periods come, and in a
loop whose link makes commands late, drops some and stalls the controller (the node's
realtime life on a loaded host): playing them keeps the single move within its criteria
where holding the last force does not.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antisway.config import load_config
from antisway.metrics import residual_sway, settle_time
from controller import AntiSwayController
from model import POS
from model.geometry import sway_angles
from sim import Simulator

TARGET = [0.5, 0.0, 0.0]


def _loop(cfg, steps: int, target=TARGET, target_at: int = 20, push=None):
    """A plain loop: per step the force sent and the forces planned 5 ahead; ``push``
    (3,) N·s on the sphere at step 100 if given."""
    sim = Simulator(cfg.plant, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    sent, planned = [], []
    for k in range(steps):
        if k == target_at:
            ctl.set_target(target)
        if k == 100 and push is not None:
            sim.push(push)
        u = ctl.step(sim.t, sim.measure())
        sent.append(u.copy())
        planned.append(ctl.forces_ahead(5))
        sim.step(u)
    return np.array(sent), np.array(planned), ctl


def test_the_forces_planned_ahead_are_the_ones_the_next_steps_compute(inverted):
    sent, planned, _ = _loop(inverted, 400)
    # from step k the plan's i-th force (i = 1…5) against the force sent at k + i,
    # beside what holding the force sent at k would be off by
    for i in (1, 3, 5):
        moved = slice(21, len(sent) - i)  # after the target arrived: no plan foresees it
        planned_error = np.abs(planned[moved, i - 1] - sent[21 + i :]).max(axis=1)
        held_error = np.abs(sent[moved] - sent[21 + i :]).max(axis=1)
        p90_planned, p90_held = np.percentile(planned_error, 90), np.percentile(held_error, 90)
        assert p90_planned < 0.1 * p90_held, (i, p90_planned, p90_held)


def test_the_forces_planned_ahead_hold_the_force_limits(inverted):
    limits = dataclasses.replace(
        inverted.controller.limits, force_min=(-8.0, -8.0, 0.0), force_max=(8.0, 8.0, 40.0)
    )
    cfg = dataclasses.replace(
        inverted, controller=dataclasses.replace(inverted.controller, limits=limits)
    )
    sent, planned, _ = _loop(cfg, 300, push=[0.3, 0.0, 0.0])
    assert np.abs(sent[:, 0]).max() == pytest.approx(8.0)  # the limit binds after the push
    assert np.abs(planned[:, :, 0]).max() == pytest.approx(8.0)
    assert np.all(planned >= np.array(limits.force_min) - 1e-12)
    assert np.all(planned <= np.array(limits.force_max) + 1e-12)


@settings(max_examples=25, deadline=None)
@given(
    target=st.tuples(*[st.floats(-0.3, 0.3)] * 3),
    steps=st.integers(1, 120),
    m=st.integers(1, 39),
)
def test_a_shorter_plan_is_the_start_of_a_longer_one(inverted, target, steps, m):
    _, _, ctl = _loop(inverted, steps, target=list(target), target_at=0)
    longer = ctl.forces_ahead(39)
    assert longer.shape == (39, 3) and np.isfinite(longer).all()
    np.testing.assert_allclose(ctl.forces_ahead(m), longer[:m], atol=1e-9)


def test_a_plan_needs_a_step_and_stays_within_the_horizon(inverted):
    ctl = AntiSwayController(inverted.plant, inverted.controller, inverted.sensors)
    with pytest.raises(RuntimeError, match="no step yet"):
        ctl.forces_ahead(3)
    ctl.step(0.0, np.zeros(10))
    with pytest.raises(ValueError, match=r"m must be in \[0, N = 40\)"):
        ctl.forces_ahead(40)
    assert ctl.forces_ahead(0).shape == (0, 3)


def _untimely_link(cfg, play: bool, seed: int, steps: int = 600) -> tuple[float, float | None]:
    """The single move through a link like the node's on a loaded host: each command
    arrives after a lognormal latency (median 3 ms, p99 20 ms at the 5 ms period) or is
    lost (10 %), and the controller stalls for 5–25 ms at 5 % of its steps, then answers
    only the newest state. Over each period the rig holds the newest command taken, its
    planned force for that period if ``play``. Returns (residual sway after 2.2 s, °,
    settle time, s)."""
    dt = cfg.controller.dt
    sim = Simulator(cfg.plant, cfg.sim, dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    rng = np.random.default_rng(seed)
    sigma = np.log(20.0 / 3.0) / 2.326
    on_wire: list[tuple[float, int, np.ndarray]] = []  # (arrival, seq, forces by period)
    taken_seq, taken = -1, np.zeros((1, 3))
    busy_until = -1.0
    t_log, position, sway = [], [], []
    for k in range(steps):
        t = sim.t
        if k == 40:
            ctl.set_target(TARGET)
        measured = sim.measure()
        if t >= busy_until:  # the controller answers the newest state
            start = max(t, busy_until)
            u = ctl.step(t, measured)
            forces = np.vstack([u, ctl.forces_ahead(10)]) if play else u[None]
            if rng.random() < 0.05:
                busy_until = t + rng.uniform(5e-3, 25e-3)
            if rng.random() >= 0.1:
                on_wire.append((start + 3e-3 * np.exp(sigma * rng.standard_normal()), k, forces))
        arrived = [c for c in on_wire if c[0] <= t + dt and c[1] > taken_seq]
        on_wire = [c for c in on_wire if c[0] > t + dt]
        if arrived:
            _, taken_seq, taken = max(arrived, key=lambda c: c[1])
        sim.step(taken[min(k - taken_seq, len(taken) - 1)] if taken_seq >= 0 else taken[0])
        x = sim.state
        t_log.append(sim.t)
        position.append(x[POS])
        sway.append(np.degrees(np.hypot(*sway_angles(x, cfg.plant.l))))
    t_log, sway = np.array(t_log), np.array(sway)
    start = 40 * dt
    return residual_sway(t_log, sway, 2.2), settle_time(
        t_log, np.array(position), sway, TARGET, t_from=start
    )


@pytest.mark.slow
def test_playing_the_plan_keeps_the_single_move_within_its_criteria_on_an_untimely_link(
    tmp_path,
):
    # the defaults (exact sensors), as the node tests' rigs: the pivot encoder's noise
    # (config/default.yaml) hides part of what the holds cost
    (tmp_path / "defaults.yaml").write_text("{}\n", encoding="utf-8")
    cfg = load_config(tmp_path / "defaults.yaml")
    # One link's draw can settle a period or two past 1.5 s either way (seed 2: 1.535 s
    # on one install, under 1.5 on another): the criteria are judged over five links,
    # and the plan against the held force link by link.
    seeds = range(1, 6)
    played = [_untimely_link(cfg, play=True, seed=seed) for seed in seeds]
    held = [_untimely_link(cfg, play=False, seed=seed) for seed in seeds]
    assert all(r < 0.1 and s is not None for r, s in played), played
    assert np.median([s for _, s in played]) < 1.5, played
    assert all(h is None or p <= h for (_, p), (_, h) in zip(played, held, strict=True)), (
        played,
        held,
    )
    assert np.median([np.inf if s is None else s for _, s in held]) > 1.5, held  # its use


def _sway_after_a_stall(cfg, stall_at: int | None, told: bool = True) -> np.ndarray:
    """The sphere's offset x_AB (400,) m over the move; from step ``stall_at`` + 1 the loop
    stalls for 3 periods while the rig plays the forces that step planned ahead. The
    controller asked for the plan, and takes the stall's forces as the planned ones; not
    ``told``: it forgets the plan, and takes them as the force it sent held."""
    sim = Simulator(cfg.plant, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    ctl.set_target(TARGET)
    sway, plan = [], np.zeros((5, 3))
    for k in range(400):
        if stall_at is not None and stall_at < k <= stall_at + 3:
            sim.step(plan[k - stall_at - 1])  # no step: the rig plays the plan
        else:
            u = ctl.step(sim.t, sim.measure())
            plan = ctl.forces_ahead(5)
            if k == stall_at and not told:
                ctl._delay.ahead = None  # as if the rig had not been sent a plan
            sim.step(u)
        sway.append(sim.state[6])
    return np.array(sway)


def test_the_periods_a_loop_skips_are_taken_as_the_planned_forces(tmp_path):
    (tmp_path / "defaults.yaml").write_text("{}\n", encoding="utf-8")
    cfg = load_config(tmp_path / "defaults.yaml")
    undisturbed = _sway_after_a_stall(cfg, None)
    for stall_at in (20, 100, 260):  # the move's start, middle and end
        told, untold = (
            np.abs(_sway_after_a_stall(cfg, stall_at, t) - undisturbed).max() for t in (True, False)
        )
        assert told < 0.7 * untold, (stall_at, told, untold)
