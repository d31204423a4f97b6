"""A move planned off the control path (AntiSwayController.prepare_target, PreparedMove.plan
on another thread, set_prepared_target between two steps) is the move set_target plans:
the same forces, step for step, against the nonlinear plant; a stale one is planned again
at adoption, as set_target would; a refused one leaves the reference as it was."""

from __future__ import annotations

import threading
from dataclasses import replace
from functools import partial

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from antisway.config import Config
from controller import AntiSwayController, ReferenceLimits, TargetError
from sim import Simulator

#: Targets inside both configurations' workspaces; the inverted pole's end-effector leads
#: its payload, so its reachable box is smaller (a far target is replanned or refused).
coordinate = st.floats(-0.6, 0.6, allow_nan=False)
targets = st.tuples(coordinate, coordinate, st.floats(-0.2, 0.4, allow_nan=False))


class Rig:
    """The controller against the nonlinear plant with the config's sensors, lockstep."""

    def __init__(self, cfg: Config) -> None:
        self.ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
        self.sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
        self.forces: list[np.ndarray] = []

    def steps(self, n: int) -> None:
        for _ in range(n):
            u = self.ctl.step(self.sim.t, self.sim.measure())
            self.sim.step(u)
            self.forces.append(u)


def _pair(cfg: Config, warm: int) -> tuple[Rig, Rig]:
    a, b = Rig(cfg), Rig(cfg)
    a.steps(warm)
    b.steps(warm)
    return a, b


@pytest.mark.parametrize("which", ["inverted", "hanging"])
@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(first=targets, second=targets, gap=st.integers(1, 150), lead=st.integers(0, 4))
def test_a_move_planned_on_another_thread_gives_set_targets_forces(
    request, which, first, second, gap, lead
):
    """Two moves, the second mid-move of the first (or after it). One rig plans each with
    set_target when it is due; the other prepares it ``lead`` periods ahead, branching
    then, plans it on a thread while it keeps stepping, and adopts it when it is due (as
    the node does when the plan is done in time). The forces agree to the last bit (a
    refusal is a refusal in both)."""
    cfg: Config = request.getfixturevalue(which)
    dt = cfg.controller.dt
    sync, prepared = _pair(cfg, 5)
    for target, wait in ((first, gap), (second, 200)):
        due = prepared.sim.t + lead * dt
        move = prepared.ctl.prepare_target(target, t=due)
        planner = threading.Thread(target=move.plan)
        planner.start()
        prepared.steps(lead)  # the control thread steps on meanwhile
        sync.steps(lead)
        planner.join()
        refused = []
        for plan in (
            partial(sync.ctl.set_target, target, t=due),
            partial(prepared.ctl.set_prepared_target, move),
        ):
            try:
                plan()
            except TargetError as exc:
                refused.append(str(exc))
        assert len(refused) in (0, 2), refused
        sync.steps(wait)
        prepared.steps(wait)
    np.testing.assert_array_equal(np.array(prepared.forces), np.array(sync.forces))


def test_a_move_made_stale_by_another_is_planned_again_from_the_new_path(hanging):
    """A move prepared before another one started is planned again when adopted, from
    the path the other one left: as set_target of it, then, would plan it."""
    cfg = hanging
    sync, prepared = _pair(cfg, 5)
    stale = prepared.ctl.prepare_target((0.4, 0.0, 0.0))
    stale.plan()
    for rig in (sync, prepared):
        rig.ctl.set_target((0.0, 0.3, 0.0))
        rig.steps(40)
    version = prepared.ctl.reference.version
    sync.ctl.set_target((0.4, 0.0, 0.0), t=stale.t)
    prepared.ctl.set_prepared_target(stale)
    assert prepared.ctl.reference.version != version
    for rig in (sync, prepared):
        rig.steps(300)
    np.testing.assert_array_equal(np.array(prepared.forces), np.array(sync.forces))
    np.testing.assert_allclose(prepared.ctl.reference.target, (0.4, 0.0, 0.0))


def test_a_retune_between_planning_and_adoption_makes_the_move_plan_again(hanging):
    """New reference limits after the move was planned: adopted, it would still be the old
    limits' move; it is planned again with the new ones (a slower move, so longer)."""
    rig = Rig(hanging)
    ctl = rig.ctl
    rig.steps(5)
    move = ctl.prepare_target((0.5, 0.0, 0.0))
    move.plan()
    fast = move.duration
    reference = hanging.controller.reference
    slow = replace(reference, velocity=tuple(0.5 * v for v in reference.velocity))
    ctl.apply(ctl.prepare(replace(hanging.controller, reference=slow), ctl.plant))
    assert ctl.set_prepared_target(move) > fast + 0.1


def test_a_refused_move_leaves_the_reference_as_it_was(inverted):
    """Mid-move, a move whose end-effector path would leave the workspace at every retry
    (the inverted pole's lead, towards the box's corner with limits far beyond the
    configured ones) is refused at adoption, and the running move's path is untouched."""
    rig = Rig(inverted)
    rig.steps(5)
    rig.ctl.set_target((0.2, 0.1, 0.0))
    rig.steps(40)
    ref = rig.ctl.reference
    times = np.linspace(rig.sim.t, ref.end_time(), 50)
    before = (ref.version, ref.start_time, ref.end_time(), ref.samples_at(times).columns())
    fierce = ReferenceLimits(velocity=(5.0,) * 3, acceleration=(50.0,) * 3, jerk=(5000.0,) * 3)
    corner = tuple(np.array(inverted.controller.limits.workspace_max) - 1e-3)
    move = rig.ctl.prepare_target(corner, fierce)
    move.plan()
    assert move.error is not None
    with pytest.raises(TargetError, match="workspace"):
        rig.ctl.set_prepared_target(move)
    after = (ref.version, ref.start_time, ref.end_time(), ref.samples_at(times).columns())
    assert after[:3] == before[:3]
    for was, now in zip(before[3], after[3], strict=True):
        np.testing.assert_array_equal(now, was)


def test_a_target_outside_the_workspace_is_refused_when_prepared(hanging):
    rig = Rig(hanging)
    rig.steps(2)
    with pytest.raises(TargetError, match="outside"):
        rig.ctl.prepare_target((5.0, 0.0, 0.0))
