"""The controller node's logic in-process: the real controller and plant, no Zenoh, no sleeps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import model
from antisway.config import load_config
from antisway.control_loop import ControlLoop, remote_reload_refusals
from antisway.messages import Command, ControllerStatus, State, Target
from antisway.sim_inbox import PlannedForces
from model import POS
from sim import Simulator
from tests.helpers import DETERMINISTIC, config, state_message

DT = 0.005
L = 0.5


def cfg_with(*overrides: str):
    return load_config(None, list(overrides))


def state(k: int, x=None, dt: float = DT) -> State:
    return State.perfect(seq=k, t=k * dt, x=x if x is not None else [0.0] * 10)


def events(out, kind=None):
    return [item for item in out if item[0] == "event" and (kind is None or item[1] == kind)]


def sway_deg(x) -> float:
    return float(model.sway_deg(x, L))


def test_each_state_gets_a_command_with_its_seq_and_the_senders_identity():
    loop = ControlLoop(cfg_with(), source="abc123")
    cmd, out = loop.state(state(0), now=0.0)
    assert cmd.seq == 0 and cmd.t == 0.0 and cmd.source == "abc123" and cmd.law
    loop.sent(120.0)
    status = loop.status()
    assert status.steps == 1 and status.step_time_us.median == 120.0
    assert status.missed_deadlines == 0 and status.skipped_states == 0
    assert [item[0] for item in out] == ["reference", "estimate", "plan"]  # due at the first state


def test_telemetry_is_decimated_in_sim_time():
    loop = ControlLoop(
        cfg_with("controller.telemetry.reference_hz=50", "controller.telemetry.plan_hz=10")
    )
    sent = [item for k in range(400) for item in loop.state(state(k), now=k * 1e-4)[1]]
    for kind, period in (("reference", 0.02), ("plan", 0.1)):  # 2 s at 5 ms
        t = np.array([item[1] for item in sent if item[0] == kind])
        assert len(t) == pytest.approx(2.0 / period, abs=1)
        assert np.all(np.abs(np.diff(t) - period) <= DT + 1e-9)


def test_a_timed_target_starts_at_the_first_state_at_its_time():
    loop = ControlLoop(cfg_with())
    loop.state(state(0), now=0.0)
    assert loop.target(Target(seq=0, t=0.1, position=[0.3, 0.0, 0.0])) == []
    for k in range(1, 20):
        loop.state(state(k), now=k * DT)
        assert loop.ctl.reference.target[0] == 0.0
    loop.state(state(20), now=20 * DT)  # t = 0.1
    assert loop.ctl.reference.target[0] == pytest.approx(0.3)


def _planned(loop: ControlLoop) -> list:
    """Plan what the loop handed to the planner, as the node's planner thread does."""
    handed, loop.to_plan = loop.to_plan, []
    for _, move, _ in handed:
        move.plan()
    return handed


def test_off_the_path_a_target_starts_when_its_plan_comes_back_branching_ahead():
    """The node's realtime path: a target's move is prepared, not planned, when it arrives;
    it starts when the planner hands it back, branching plan_lead_s after the last
    state; its forces are those of a loop that set the target at that branch time."""
    off, inline = ControlLoop(cfg_with(*DETERMINISTIC)), ControlLoop(cfg_with(*DETERMINISTIC))
    off.plan_off_path, off.plan_lead_s = True, 2 * DT
    for k in range(10):
        off.state(state(k), now=k * DT)
        inline.state(state(k), now=k * DT)
    target = Target(seq=0, t=0.0, position=[0.3, 0.0, 0.0])
    assert off.target(target) == [] and off.ctl.reference.target[0] == 0.0
    off.state(state(10), now=10 * DT)  # still the old plan: the move is being planned
    inline.state(state(10), now=10 * DT)
    [(_, move, timed)] = _planned(off)
    assert not timed and move.t == pytest.approx(11 * DT)
    assert off.planned(target, move, timed) == []
    inline.ctl.set_target(target.position, t=move.t)
    assert off.ctl.reference.target[0] == pytest.approx(0.3)
    for k in range(11, 300):
        a, _ = off.state(state(k, x=inline.ctl.estimate), now=k * DT)
        b, _ = inline.state(state(k, x=inline.ctl.estimate), now=k * DT)
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9)  # N


def test_off_the_path_a_timed_target_starts_at_its_time_with_its_plan_or_without_it():
    """A timed target is prepared when it arrives and starts at the first state at its
    time: with its move if the planner gave it back by then, else planned right there
    (and the plan coming back later is dropped)."""
    for in_time in (True, False):
        loop = ControlLoop(cfg_with())
        loop.plan_off_path = True
        loop.state(state(0), now=0.0)
        target = Target(seq=1, t=0.1, position=[0.3, 0.0, 0.0])
        loop.target(target)
        handed = loop.to_plan if not in_time else _planned(loop)
        if in_time:
            loop.planned(*handed[0])
        for k in range(1, 20):
            loop.state(state(k), now=k * DT)
            assert loop.ctl.reference.target[0] == 0.0
        loop.state(state(20), now=20 * DT)  # t = 0.1
        assert loop.ctl.reference.target[0] == pytest.approx(0.3)
        version = loop.ctl.reference.version
        if not in_time:
            _planned(loop)
            assert loop.planned(*handed[0]) == []
            assert loop.ctl.reference.version == version  # not started twice


def test_off_the_path_a_refused_move_is_reported_when_its_plan_comes_back():
    """(The inverted pole's lead takes its end-effector out of the box towards a corner
    at limits far beyond the configured ones, at every retry.)"""
    loop = ControlLoop(cfg_with())
    loop.plan_off_path = True
    loop.state(state(0), now=0.0)
    corner = list(np.array(loop.cfg.controller.limits.workspace_max) - 1e-3)
    fierce = {"velocity": [5.0] * 3, "acceleration": [50.0] * 3, "jerk": [5000.0] * 3}
    target = Target(seq=4, t=0.0, position=corner, **fierce)
    assert loop.target(target) == []
    [(_, move, timed)] = _planned(loop)
    out = loop.planned(target, move, timed)
    assert "target 4" in events(out, "target_rejected")[0][2]
    assert loop.status().targets_rejected == 1


def test_a_bad_target_is_rejected_and_counted():
    loop = ControlLoop(cfg_with())
    out = loop.target(Target(seq=3, t=0.0, position=[5.0, 0.0, 0.0]))
    assert "outside the workspace" in events(out, "target_rejected")[0][2]
    out = loop.bad_target("position.1: bad", b"{junk", now=0.0)
    assert "position.1" in events(out, "bad_message")[0][2]
    assert loop.status().targets_rejected == 2


def test_bad_state_events_are_rate_limited_on_the_callers_clock():
    loop = ControlLoop(cfg_with())
    reported = sum(len(loop.bad_state("x: bad", b"junk", now=0.0)) for _ in range(100))
    assert reported == 20  # BAD_MESSAGE_EVENTS_PER_S, the rest only counted
    assert len(loop.bad_state("x: bad", b"junk", now=1.0)) == 1  # tokens come back
    assert loop.status().states_rejected == 101


def test_the_watchdog_faults_after_the_timeout_and_the_next_state_resumes():
    loop = ControlLoop(cfg_with("controller.state_timeout_s=0.25"))
    for k in range(10):
        loop.state(state(k), now=k * DT)
    last = 9 * DT
    assert events(loop.tick(last + 0.2)) == []
    assert loop.next_tick(last + 0.2) <= last + 0.25 + 1e-3
    out = loop.tick(last + 0.3)
    assert "no state for 0.300 s" in events(out, "state_timeout")[0][2]
    assert events(loop.tick(last + 0.4), "state_timeout") == []  # once per episode
    assert loop.status().fault == "state_timeout"
    x = [0.2, 0, 0, 0, 0, 0, 0, 0, 0, 0]  # it moved meanwhile: restart from there
    cmd, out = loop.state(state(100, x), now=last + 0.5)
    assert cmd is not None and "after state_timeout" in events(out, "state_resumed")[0][2]
    assert loop.status().fault is None
    assert loop.ctl.reference.at(100 * DT)[0][0] == pytest.approx(0.2)


def test_a_move_a_gap_interrupts_goes_on_to_its_target_from_where_the_rig_is():
    cfg = cfg_with("controller.state_timeout_s=0.25", "controller.solver.time_limit_fraction=null")
    loop = ControlLoop(cfg)
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt)
    loop.state(state_message(sim, 0), now=0.0)
    loop.target(Target(seq=0, t=0.0, position=[0.5, 0.0, 0.0]))
    now = 0.0
    for k in range(1, 1200):
        now += DT if k != 120 else 0.5  # mid-move, half a second without states
        if k == 120:
            assert events(loop.tick(now), "state_timeout")
        cmd, out = loop.state(state_message(sim, k), now=now)
        if k == 120:
            assert "towards the same target" in events(out, "state_resumed")[0][2]
        sim.step(cmd.u)
    assert sim.state[POS][0] == pytest.approx(0.5, abs=0.01) and sway_deg(sim.state) < 0.1


def test_sim_time_running_backwards_restarts_and_drops_the_timed_targets():
    loop = ControlLoop(cfg_with())
    for k in range(10):
        loop.state(state(k), now=k * DT)
    loop.target(Target(seq=0, t=1.0, position=[0.3, 0.0, 0.0]))
    cmd, out = loop.state(state(0), now=0.1)  # a restarted sim
    assert cmd is not None and "restarted sim" in events(out, "state_resumed")[0][2]
    for k in range(1, 300):
        loop.state(state(k), now=0.1 + k * DT)
    assert loop.ctl.reference.target[0] == 0.0


def test_skipped_states_are_counted():
    loop = ControlLoop(cfg_with())
    loop.state(state(0), now=0.0)
    cmd, _ = loop.state(state(4), now=0.02, skipped=3)
    assert cmd.seq == 4 and loop.status().skipped_states == 3


def test_a_status_is_due_at_the_status_rate_on_the_callers_clock():
    loop = ControlLoop(cfg_with("controller.telemetry.status_hz=5"))
    times = np.arange(0.0, 1.0, 0.01)
    statuses = [item for now in times for item in loop.tick(float(now)) if item[0] == "status"]
    assert len(statuses) == 5 and isinstance(statuses[0][1], ControllerStatus)


def test_a_standby_steps_every_state_without_commanding_until_it_takes_over():
    active, standby = ControlLoop(cfg_with(), "a"), ControlLoop(cfg_with(), "b", standby=True)
    target = Target(seq=0, t=0.05, position=[0.4, 0.0, 0.0])
    sim = Simulator(active.cfg.truth, active.cfg.sim, DT)
    u_active = u_standby = None
    for loop in (active, standby):
        assert loop.target(target) == []
    for k in range(200):
        s = state_message(sim, k)
        cmd, _ = active.state(s, now=k * DT)
        shadow, _ = standby.state(s, now=k * DT)
        assert shadow is None
        u_active, u_standby = np.array(cmd.u), standby.ctl.stats.u
        sim.step(cmd.u)
    assert standby.status().standby and standby.status().steps == 200
    # The shadow's force is the active's (same states, same targets): no jump on take-over.
    assert np.abs(np.subtract(u_standby, u_active)).max() < 0.05
    pending, out = standby.take_over("test")
    assert "takes over" in events(out, "took_over")[0][2]
    assert pending.seq == 199 and pending.source == "b"  # the last state, answered at once
    cmd, _ = standby.state(state_message(sim, 200), now=1.0)
    assert cmd.source == "b" and np.abs(np.subtract(cmd.u, u_active)).max() < 2.0


def test_a_prepared_retune_applies_between_steps():
    loop = ControlLoop(cfg_with())
    loop.state(state(0), now=0.0)
    new = cfg_with(
        "controller.limits.force_max=[10,10,60]", "controller.limits.force_min=[-10,-10,0]"
    )
    out = loop.apply(new, loop.ctl.prepare(new.controller), "test")
    assert events(out, "config_applied") and loop.cfg is new
    loop.target(Target(seq=0, t=0.0, position=[0.5, 0.0, 0.0]))
    peak = max(abs(loop.state(state(k), now=k * DT)[0].u[0]) for k in range(1, 100))
    assert peak == pytest.approx(10.0, abs=1e-6)


# -- the remote reload policy -----------------------------------------------------------
def test_a_remote_reload_may_tighten_limits_and_tune_weights():
    file = cfg_with()
    new = cfg_with(
        "controller.limits.force_max=[20,20,60]",
        "controller.limits.force_min=[-20,-20,0]",
        "controller.limits.sway_deg=10",
        "controller.limits.workspace_max=[0.5,0.5,0.5]",
        "controller.limits.velocity_max=[1,1,1]",
        "controller.weights.sway=300",
    )
    assert remote_reload_refusals(file, new) == []


@pytest.mark.parametrize(
    "override, why",
    [
        (
            "controller.limits.force_max=[60,40,60]",
            "limits.force_max: [60.0, 40.0, 60.0] is looser",
        ),
        ("controller.limits.force_min=[-40,-50,0]", "limits.force_min"),
        (
            "controller.limits.sway_deg=30",
            "limits.sway_deg: 30.0 is looser than the config file's 20.0",
        ),
        ("controller.limits.workspace_min=[-2,-1,-0.5]", "limits.workspace_min"),
        ("controller.reference.velocity=[2,0.8,0.5]", "reference.velocity"),
        ("controller.horizon=20", "controller.horizon: 40 → 20: only the config file"),
        ("sim.seed=3", "sim: a remote reload may change only controller settings"),
    ],
)
def test_a_remote_reload_never_loosens_a_limit_beyond_the_files(override, why):
    refusals = remote_reload_refusals(cfg_with(), cfg_with(override))
    assert len(refusals) == 1 and why in refusals[0]


def test_a_tightened_file_limit_still_binds_a_remote_reload():
    file = cfg_with("controller.limits.sway_deg=12")
    assert remote_reload_refusals(file, cfg_with("controller.limits.sway_deg=15"))
    assert not remote_reload_refusals(file, cfg_with("controller.limits.sway_deg=11"))


# -- delay compensation -----------------------------------------------------------------
def single_move_with_delay(
    delay_steps: int,
    told: bool,
    identify: bool = True,
    drop=0.0,
    unanswered=0.0,
    seed=1,
    ahead: bool = False,
):
    """The single move (0.5 m along x) in-process with the real plant and its pivot
    encoder, the command reaching it ``delay_steps`` periods late and a share ``drop`` of
    commands lost, a share ``unanswered`` of the states never given to the loop (a node
    that answers only the newest of two); over a period without a fresh command the rig
    plays the newest one's planned force (the sim's :class:`PlannedForces`) if the loop
    sends them (``ahead``; else ``controller.ahead_s = 0`` and the rig holds the last
    force). The delay ``told`` to the loop or not, measured by the controller or not.
    Returns (max sway °, final error m, the delay the loop compensates at the end, the
    largest sway over the last second °)."""
    cfg = cfg_with(
        f"controller.delay.identify={str(identify).lower()}",
        *([] if ahead else ["controller.ahead_s=0"]),
    )
    loop = ControlLoop(cfg, delay_steps=delay_steps if told else None)
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    rng = np.random.default_rng(seed)
    loop.target(Target(seq=0, t=0.2, position=[0.5, 0.0, 0.0]))
    line: list[Command | None] = [None] * delay_steps  # on the wire, one slot per period
    current: PlannedForces | None = None
    peak = at_rest = 0.0
    steps = int(5.0 / cfg.controller.dt)
    for k in range(steps):
        if unanswered and rng.random() < unanswered:
            line.append(None)  # no command for this state
        else:
            cmd, _ = loop.state(state_message(sim, k), now=sim.t)
            line.append(cmd)
        arriving = line.pop(0)
        if arriving is not None and rng.random() >= drop:
            current = PlannedForces(arriving)
        sim.step(sim.safe_force() if current is None else current.at(k))
        assert sim.fault is None
        peak = max(peak, sway_deg(sim.state))
        if k >= steps - round(1.0 / cfg.controller.dt):
            at_rest = max(at_rest, sway_deg(sim.state))
    return peak, abs(sim.state[POS][0] - 0.5), loop.status().delay_steps, at_rest


@pytest.mark.slow
def test_delay_compensation_keeps_the_single_move_within_bounds():
    # The single move's bounds: sway < 16°, final error < 1 cm. 20 ms of command delay
    # (4 periods of 5 ms) costs sway and leaves mm of oscillation when nobody compensates
    # it; told, the move is as without delay, also with 10 % of the commands lost; untold,
    # the controller measures it from the response and compensates it too. At 40 ms the
    # uncompensated loop fails.
    sway_free, _ = single_move_with_delay(0, told=False)[:2]
    sway_off, error_off = single_move_with_delay(4, told=False, identify=False)[:2]
    sway_on, error_on = single_move_with_delay(4, told=True)[:2]
    assert sway_on < 16.0 and error_on < 0.001
    assert sway_on < sway_free + 0.1 < sway_off and error_on < error_off
    sway_found, error_found = single_move_with_delay(4, told=False)[:2]
    assert sway_found < 16.0 and error_found < 0.001 and sway_found < sway_off
    sway_drop, error_drop = single_move_with_delay(4, told=True, drop=0.1)[:2]
    assert sway_drop < 16.0 and error_drop < 0.001
    assert single_move_with_delay(8, told=False, identify=False)[0] > 16.0
    sway_40, error_40 = single_move_with_delay(8, told=False)[:2]
    assert sway_40 < 16.0 and error_40 < 0.001


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_delay_is_measured_when_the_loop_leaves_states_unanswered(seed):
    """Four untold periods, and 30 % of the states never reach the loop (a node that
    answers only the newest of two): the forces sent are one per period again (the rig
    held the last through the gap) and no velocity difference spans one, so the
    measurement finds the delay (without that: 0 periods with the first seed, 0.97°
    left at rest)."""
    sway, error, found, _ = single_move_with_delay(4, told=False, unanswered=0.3, seed=seed)
    assert found == 4
    assert sway < 16.0 and error < 0.001


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_rig_that_plays_the_plan_rides_an_untold_delay_and_unanswered_states(seed):
    """The same link, the delay not measured, with the forces planned ahead played
    (``Command.ahead``): the command answering state k reaches the rig at period k + 4
    and gives it the force it planned for that period, so the plan itself compensates the
    delay (in the linear model the planned force is the same feedback on the predicted
    state). Holding the force instead leaves the load swinging 0.8–1.4° at rest."""
    played = single_move_with_delay(
        4, told=False, identify=False, unanswered=0.3, seed=seed, ahead=True
    )
    held = single_move_with_delay(4, told=False, identify=False, unanswered=0.3, seed=seed)
    sway, error, _, at_rest = played
    assert sway < 13.0 and error < 0.001 and at_rest < 0.01
    assert held[3] > 0.5  # what the plan is for


def test_settings_stay_frozen_dataclasses():  # the policy walks them with dataclasses.fields
    assert dataclasses.is_dataclass(cfg_with().controller.limits)


def test_the_compensated_delay_can_change_on_the_fly():
    loop = ControlLoop(cfg_with())
    assert "4 control periods" in events(loop.set_delay(4, "test"), "config_applied")[0][2]
    assert loop.set_delay(4, "again") == [] and loop.status().delay_steps == 4
    loop.set_delay(0, "off")
    assert loop.ctl.delay_steps == 0 and loop.status().delay_steps == 0
    with pytest.raises(ValueError, match=">= 0"):
        loop.set_delay(-1, "bad")


def test_off_the_path_the_hoisting_crane_takes_a_move_to_where_its_load_rests():
    """The planner thread's work for the hoisting crane (speed-mode drives): a target
    where the load already hangs, before and after a move, is a move of no length, not a
    refusal or a planner's crash (a path of one sample had no setpoint to check)."""
    loop = ControlLoop(config("crane_hoist.yaml"))
    loop.plan_off_path = True
    dt = loop.cfg.controller.dt
    rest = list(loop.cfg.rig_sim.initial_state)
    loop.state(state(0, x=rest, dt=dt), now=0.0)
    for seq, position in enumerate(([0.0, 0.0, 0.0], [0.4, 0.0, 0.3], [0.4, 0.0, 0.3])):
        target = Target(seq=seq, t=0.0, position=position)
        assert loop.target(target) == []
        [(_, move, timed)] = _planned(loop)
        assert move.error is None
        assert loop.planned(target, move, timed) == []
    assert loop.status().targets_rejected == 0


@pytest.mark.parametrize("name", ["default.yaml", "crane_hoist.yaml"])
def test_before_its_first_state_the_status_names_the_rest_as_the_target(name):
    """The target frame starts where the rig rests: before any state the status says
    (0, 0, 0), not the controller's own frame's start (the hoisting crane's trolley, 2 m
    above its load, read (0, 0, 2) in the target frame)."""
    loop = ControlLoop(config(name))
    assert list(loop.status().target) == [0.0, 0.0, 0.0]
    dt = loop.cfg.controller.dt
    start = loop.cfg.rig_sim.initial_state  # None: the pole's rest, zeros
    loop.state(state(0, x=None if start is None else list(start), dt=dt), now=0.0)
    assert loop.status().target == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
