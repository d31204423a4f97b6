"""The controller node as a real process against the real sim node, over real Zenoh."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import signal
import time

import numpy as np
import pytest
import zenoh

import model
from antisway import bus
from antisway.config import load_config
from antisway.controller_node import overrides_from_payload
from antisway.messages import (
    Command,
    ControllerStatus,
    Event,
    Plan,
    ReferenceSample,
    Status,
    Target,
    Truth,
)
from controller import build_reference
from model import POS
from tests.helpers.live import Collector, wait_alive, wait_until

L = 0.5  # the default pole length, m
TILT = [0, 0, 0, 0, 0, 0, L * math.sin(math.radians(5.0)), 0, 0, 0]  # 5° initial x_AB
LOCKSTEP = {"mode": "lockstep", "command_timeout_s": 1.0}


def sway_deg(x) -> float:
    return float(model.sway_deg(x, L))


class Rig:
    """A lockstep sim and a controller process, with the test's collectors on every topic."""

    def __init__(self, spawn, write_config, session, keys, watch=False, **sections):
        sections.setdefault("sim", {})
        sections["sim"] = {**LOCKSTEP, **sections["sim"]}
        self.path = write_config(**sections)
        self.cfg = load_config(self.path)
        self.spawn, self.session, self.keys = spawn, session, keys
        self.states = Collector(session, keys.truth, Truth)  # the sim's truth beside each state
        self.cmds = Collector(session, keys.cmd, Command)
        self.references = Collector(session, keys.reference, ReferenceSample)
        self.plans = Collector(session, keys.plan, Plan)
        self.statuses = Collector(session, keys.status, Status)
        self.events = Collector(session, keys.events, Event)
        self.target_pub = bus.declare_publisher(session, keys.target, "target")
        self.target_seq = 0
        self.sim = self.start_sim()
        args = ["controller", "--config", self.path, *(["--watch"] if watch else [])]
        self.controller = spawn(args)
        self.controller.wait_for_output("antisway controller: rig")
        self.cmds.wait_for(lambda c: True, 30.0, "the first command")

    def start_sim(self):
        sim = self.spawn(["sim", "--config", self.path])
        sim.wait_for_output("listening on")
        # Once the sim answers a query, it has our subscriptions too: no state is missed.
        wait_alive(self.session, self.keys.alive_sim)
        return sim

    def send_target(self, position, **limits) -> float:
        """Publish a target; returns the sim time of the newest state when sent, s."""
        t = self.states.snapshot()[-1].t
        msg = Target(seq=self.target_seq, t=t, position=position, **limits)
        self.target_seq += 1
        bus.publish(self.target_pub, msg)
        return t

    def wait_sim_time(self, t: float, timeout: float = 30.0) -> None:
        self.states.wait_for(lambda s: s.t >= t, timeout, f"sim time {t:.3f} s")

    def controller_statuses(self) -> list[ControllerStatus]:
        return [s for s in self.statuses.snapshot() if s.node == "controller"]

    def event(self, kind: str, timeout: float = 5.0, after: int = 0) -> Event:
        return wait_until(
            lambda: next(
                (e for e in self.events.snapshot()[after:] if e.kind == kind),
                None,
            ),
            timeout,
            f"a {kind!r} event",
        )

    def move_done(self, since_t: float, timeout: float = 30.0) -> float:
        """The sim time the reference of a move started after ``since_t`` reports done."""
        moving = self.references.wait_for(
            lambda r: r.t >= since_t and not r.done, timeout, "the move starting"
        )
        return self.references.wait_for(
            lambda r: r.t > moving.t and r.done, timeout, "the reference reaching its target"
        ).t


@pytest.fixture
def rig(spawn, write_config, tool_session, bus_keys):
    return lambda **kw: Rig(spawn, write_config, tool_session, bus_keys, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("receive", ["callback", "spin"])
def test_a_move_in_lockstep_damps_the_sway_and_answers_every_state(rig, receive):
    """Both ways of receiving states (bus.receive): Zenoh's callback, or a control
    thread polling a queue."""
    r = rig(
        sim={"initial_state": TILT},
        controller={"telemetry": {"status_hz": 20.0}},
        bus={"receive": receive},
    )
    limits = r.cfg.controller.limits
    r.wait_sim_time(0.5)  # the 5° tilt is caught first
    target = [0.5, 0.0, 0.0]
    t_sent = r.send_target(target)
    t_end = r.move_done(t_sent)
    r.wait_sim_time(t_end + 1.6)
    assert r.sim.stop() == 0
    last_seq = r.states.snapshot()[-1].seq
    r.cmds.wait_for(lambda c: c.seq == last_seq, 5.0, "the answer to the last state")
    states, cmds = r.states.snapshot(), r.cmds.snapshot()

    # The reference topic's move takes Ruckig's time-optimal duration for it, plus at most
    # the payload plan's shaping (the move starts from the tilt, so not exactly that).
    plain = dataclasses.replace(
        r.cfg.controller, plan=dataclasses.replace(r.cfg.controller.plan, payload=False)
    )
    fastest = build_reference(r.cfg.plant, plain).set_target(0.0, target)
    shaped = build_reference(r.cfg.plant, r.cfg.controller).set_target(0.0, target)
    t_start = next(x.t for x in r.references.snapshot() if x.t >= t_sent and not x.done)
    period = 1.0 / r.cfg.controller.telemetry.reference_hz
    assert fastest - 2 * period <= t_end - t_start <= shaped + (shaped - fastest) + 2 * period

    # Every state k is answered by exactly one command with seq k.
    seqs = [s.seq for s in states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert [c.seq for c in cmds] == seqs
    assert {c.law for c in cmds} <= {"mpc", "shifted", "lqr"}

    u = np.array([c.u for c in cmds])
    assert np.all(u >= np.array(limits.force_min) - 1e-9)
    assert np.all(u <= np.array(limits.force_max) + 1e-9)
    assert max(sway_deg(s.x) for s in states) <= limits.sway_deg
    assert max(sway_deg(s.x) for s in states[:5]) == pytest.approx(5.0, abs=0.1)
    settled = [s for s in states if s.t >= t_end + 1.5]
    assert settled, "no state after the settling window"
    for s in settled:
        assert np.linalg.norm(np.array(s.x[POS]) - target) < 0.01, s
        assert sway_deg(s.x) < 0.5, s

    # The plan's sphere sits a pole length from its end-effector, above it (inverted).
    plan = r.plans.snapshot()[-1]
    ee, sphere = np.array(plan.end_effector), np.array(plan.sphere)
    assert len(ee) == r.cfg.controller.horizon + 1 and plan.dt == r.cfg.controller.dt
    assert np.linalg.norm(sphere - ee, axis=1) == pytest.approx(L)
    assert np.all(sphere[:, 2] > ee[:, 2])

    # Loop latency from the test's side: state published → its command received.
    arrival_state = dict(zip(seqs, r.states.arrival, strict=True))
    latency = [(a - arrival_state[c.seq]) * 1e6 for c, a in zip(cmds, r.cmds.arrival, strict=True)]
    periods = [s for s in r.controller_statuses() if s.step_time_us is not None]
    step = [s.step_time_us for s in periods]
    print(
        f"\nloop latency (test side) median {np.median(latency):.0f} µs, "
        f"p99 {np.percentile(latency, 99):.0f} µs over {len(latency)} steps; node step time "
        f"over {len(step)} status periods: median of medians "
        f"{np.median([p.median for p in step]):.0f} µs, "
        f"worst p99 {max(p.p99 for p in step):.0f} µs; solve median of medians "
        f"{np.median([s.solve_time_us.median for s in periods]):.0f} µs"
    )
    # (timed, not asserted: the loop's latency is the benchmark's, bench/latency.py; in
    # lockstep the sim waits for every answer, and a spinning control thread starved by a
    # loaded machine answered at a 7 ms median in the stress run, correctly)
    status = periods[-1]  # the last period with steps (the sim is stopped now)
    assert status.steps >= len(seqs) - 2 and status.fault is None and status.law == "mpc"
    assert status.target == tuple(target) and status.reference_done


@pytest.mark.slow
def test_bad_targets_and_states_are_rejected_and_the_node_keeps_running(rig, tool_session):
    r = rig(controller={"telemetry": {"status_hz": 20.0}})
    r.wait_sim_time(0.1)
    t0 = r.send_target([5.0, 0.0, 0.0])
    outside = r.event("target_rejected")
    assert outside.source == "controller" and "outside the workspace" in outside.reason
    assert "x = 5" in outside.reason
    r.send_target([0.2, 0.0, 0.0], velocity=[-1.0, 1.0, 1.0])
    wait_until(
        lambda: sum(e.kind == "target_rejected" for e in r.events.snapshot()) == 2, 5.0, "2nd"
    )
    assert "velocity" in [e for e in r.events.snapshot() if e.kind == "target_rejected"][1].reason

    state_pub = tool_session.declare_publisher(r.keys.state)
    target_pub = tool_session.declare_publisher(r.keys.target)
    target_pub.put(b"not json")
    target_pub.put(b'{"v":1,"seq":9,"t":0,"position":[0.1,"0",0]}')
    state_pub.put(
        b'{"v":1,"seq":100000,"t":0,"samples":[{"channel":"sway","t":0,"values":[1,2,3]}]}'
    )
    state_pub.put(
        b'{"v":1,"seq":100001,"t":0,"samples":[{"channel":"position","t":0,"values":[0,NaN,0]}]}'
    )
    bad = wait_until(
        lambda: len(b := [e for e in r.events.snapshot() if e.kind == "bad_message"]) >= 4 and b,
        5.0,
        "four bad_message events",
    )
    targets = [e.reason for e in bad if e.topic == "target"]
    states = [e.reason for e in bad if e.topic == "state"]
    assert len(targets) == 2 and len(states) == 2  # in order per topic, not across topics
    assert "Invalid JSON" in targets[0] and "position.1" in targets[1]
    assert "at most 2 items" in states[0] and "finite" in states[1]

    # No motion, no answer to the bad states, and the node still answers the sim.
    r.wait_sim_time(t0 + 0.5)
    assert all(abs(s.x[POS][0]) < 1e-6 for s in r.states.snapshot())
    assert all(c.seq < 100000 for c in r.cmds.snapshot())
    status = wait_until(
        lambda: next(
            (s for s in reversed(r.controller_statuses()) if s.states_rejected == 2), None
        ),
        5.0,
        "a status counting the bad states",
    )
    assert status.targets_rejected == 4 and status.target == (0.0, 0.0, 0.0)
    t1 = r.send_target([0.2, 0.0, 0.0])  # and a good target still moves it
    r.wait_sim_time(r.move_done(t1) + 1.5)
    assert r.states.snapshot()[-1].x[POS][0] == pytest.approx(0.2, abs=0.01)


@pytest.mark.slow
def test_watchdog_faults_without_states_and_resumes_from_the_measured_state(rig):
    timeout = 0.25
    r = rig(controller={"state_timeout_s": timeout, "telemetry": {"status_hz": 20.0}})
    r.wait_sim_time(0.05)
    r.wait_sim_time(r.move_done(r.send_target([0.3, 0.0, 0.0])) + 1.5)
    assert r.sim.stop() == 0
    last_state = r.states.arrival[-1]
    fault = r.event("state_timeout")
    fault_at = r.events.arrival[r.events.snapshot().index(fault)]
    silent = float(re.search(r"no state for ([0-9.]+) s", fault.reason)[1])
    assert fault.source == "controller" and silent >= timeout  # its own clock, rounded to ms
    assert fault_at - last_state < timeout + 2.0  # prompt, with room for a loaded machine
    wait_until(
        lambda: any(s.fault == "state_timeout" for s in r.controller_statuses()),
        5.0,
        "a status with the fault",
    )
    n = len(r.controller_statuses())  # 20 Hz: 0.75 s, three timeouts' worth, more of them
    wait_until(lambda: len(r.controller_statuses()) >= n + 15, 10.0, "more statuses")
    assert sum(e.kind == "state_timeout" for e in r.events.snapshot()) == 1, "one event"

    n_states, n_cmds = len(r.states.snapshot()), len(r.cmds.snapshot())
    r.sim = r.start_sim()  # a new sim, at rest at the origin, where the old one was at 0.3 m
    resumed = r.event("state_resumed", timeout=30.0)
    assert "state_timeout" in resumed.reason
    wait_until(lambda: len(r.cmds.snapshot()) > n_cmds + 100, 30.0, "commands flowing again")
    after = r.states.snapshot()[n_states:]
    assert after[0].seq < 10  # a new sim (this test's subscriber may match after state 0)
    answered = {c.seq for c in r.cmds.snapshot()[n_cmds:]}
    assert {s.seq for s in after[:100]} <= answered
    # The reference restarted where the new sim is: it holds the origin instead of pulling
    # it back to 0.3 m (which would saturate u_x at 40 N).
    assert all(abs(s.x[POS][0]) < 5e-3 for s in after)
    assert all(abs(c.u[0]) < 5.0 for c in r.cmds.snapshot()[n_cmds:])
    status = wait_until(
        lambda: next(
            (s for s in reversed(r.controller_statuses()) if s.fault is None and s.steps), None
        ),
        2.0,
        "a status without the fault",
    )
    assert status.target == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


def reload(session: zenoh.Session, keys: bus.Keys, payload: dict | None) -> tuple[bool, str]:
    """Query the controller's config/reload; (ok, reply text)."""
    text = "" if payload is None else json.dumps(payload)
    replies = list(session.get(keys.config_reload, payload=text, timeout=10.0))
    assert len(replies) == 1, replies
    reply = replies[0]
    if reply.ok is not None:
        return True, reply.ok.payload.to_string()
    return False, reply.err.payload.to_string()


@pytest.mark.slow
def test_live_reload_applies_valid_controller_changes_and_keeps_the_config_on_bad_ones(
    rig, tool_session, bus_keys
):
    r = rig(watch=True)
    alive: list[zenoh.SampleKind] = []
    _sub = tool_session.liveliness().declare_subscriber(
        bus_keys.alive_controller, lambda s: alive.append(s.kind), history=True
    )
    wait_alive(tool_session, bus_keys.alive_controller)

    def peak_force_x(target) -> float:
        n = len(r.cmds.snapshot())
        r.wait_sim_time(r.move_done(r.send_target(target)) + 0.3)
        return max(abs(c.u[0]) for c in r.cmds.snapshot()[n:])

    before = peak_force_x([0.5, 0.0, 0.0])  # the default ±40 N
    assert before > 10.0
    ok, text = reload(
        tool_session,
        bus_keys,
        {
            "controller.limits.force_max": [20.0, 20.0, 60.0],
            "controller": {"limits": {"force_min": [-20.0, -20.0, 0.0]}},
        },
    )
    assert ok and text == "ok"
    applied = r.event("config_applied")
    assert "controller.limits.force_max: [40.0, 40.0, 60.0] → [20.0, 20.0, 60.0]" in applied.reason
    # The new bound holds, and the planner shapes the next move for it: a gentler one.
    after = peak_force_x([0.0, 0.0, 0.0])
    assert after <= 20.0 + 1e-6 and after < 0.9 * before

    # A remote reload never loosens a limit beyond the file's (±40 N, 20°).
    n = len(r.events.snapshot())
    ok, text = reload(tool_session, bus_keys, {"controller.limits.force_max": [60, 60, 60]})
    assert not ok and "force_max: [60.0, 60.0, 60.0] is looser than the config file's" in text
    assert "may only tighten" in r.event("config_rejected", after=n).reason
    n = len(r.events.snapshot())
    ok, text = reload(tool_session, bus_keys, {"controller.limits.sway_deg": 60})
    assert not ok and "sway_deg" in text
    assert "sway_deg" in r.event("config_rejected", after=n).reason  # its event first
    n = len(r.events.snapshot())
    ok, text = reload(tool_session, bus_keys, {"controller.horizon": 0})
    assert not ok and "controller.horizon" in text and "must be >= 1" in text
    rejected = r.event("config_rejected", after=n)
    assert "controller.horizon" in rejected.reason and "running config stays" in rejected.reason
    ok, text = reload(tool_session, bus_keys, {"controller.limits.force_max": [20, 20, 10]})
    assert not ok and "weight" in text
    assert peak_force_x([0.5, 0.0, 0.0]) <= 20.0 + 1e-6  # still ±20 N

    # --watch: an invalid edit is rejected; a plant change is reported as needing a restart.
    n = len(r.events.snapshot())
    replace_file(r.path, r.path.read_text() + "controller:\n  horizn: 3\n")
    assert "did you mean 'horizon'" in r.event("config_rejected", after=n).reason
    n = len(r.events.snapshot())
    # one atomic write: the watcher polls at 2 Hz and could read a first write alone,
    # or a file half written (it once saw sim and bus gone, and no plant yet)
    edited = r.path.read_text().replace("horizn: 3", "dt: 0.004") + "plant:\n  m_s: 0.3\n"
    replace_file(r.path, edited)
    restart = r.event("restart_required", after=n)
    assert "plant" in restart.reason and "sim's step" in restart.reason
    applied = r.event("config_applied", after=n)
    assert "controller.dt: 0.005 → 0.004" in applied.reason
    assert "force_max" not in applied.reason  # the query's overrides stay in force

    before = len(r.controller_statuses())
    signalled = time.perf_counter()
    assert r.controller.stop(signal.SIGTERM) == 0, r.controller.output()
    wait_until(lambda: zenoh.SampleKind.DELETE in alive, 5.0, "the liveliness token dropped")
    final = wait_until(lambda: r.controller_statuses()[before:], 2.0, "the final status")
    assert final[-1].steps > 0
    assert r.statuses.arrival[-1] > signalled


def replace_file(path, text: str) -> None:
    """Write ``path`` whole at once, as an editor that saves by renaming does: a reader
    sees the old file or the new one, never a half-written one."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(text, encoding="utf-8")
    os.replace(partial, path)


def test_reload_payloads_become_dotted_overrides():
    assert overrides_from_payload(b"") == []
    assert overrides_from_payload(b'{"a.b": [1, 2], "c": {"d": {"e": "x"}, "f": null}}') == [
        "a.b=[1, 2]",
        'c.d.e="x"',
        "c.f=null",
    ]
    assert overrides_from_payload(b"controller:\n  horizon: 20\n") == ["controller.horizon=20"]
    with pytest.raises(ValueError, match="expected a mapping"):
        overrides_from_payload(b"[1, 2]")
    with pytest.raises(ValueError, match="malformed"):
        overrides_from_payload(b"{a: [")


@pytest.mark.slow
def test_one_controller_per_rig_and_a_hot_standby_takes_over_a_killed_one(rig, spawn, bus_keys):
    r = rig()
    second = spawn(["controller", "--config", r.path])
    assert second.popen.wait(30) == 2
    assert "already has a controller" in second.output() and "--standby" in second.output()
    standby = spawn(["controller", "--config", r.path, "--standby"])
    standby.wait_for_output("hot standby")
    wait_until(
        lambda: any(s.standby and s.steps > 0 for s in r.controller_statuses()),
        30.0,
        "the standby following the states",
    )
    # A target ahead in sim time: both controllers start the move at the same state.
    t0 = r.states.snapshot()[-1].t + 0.2
    bus.publish(r.target_pub, Target(seq=0, t=t0, position=[0.5, 0.0, 0.0]))
    r.wait_sim_time(t0 + 0.6)  # mid-move, the pendulum swinging
    r.controller.stop(signal.SIGKILL)
    r.wait_sim_time(t0 + 4.5, timeout=60.0)
    cmds = sorted(r.cmds.snapshot(), key=lambda c: c.seq)
    first = cmds[0].source
    assert first and all(c.source for c in cmds)
    mine = [c for c in cmds if c.source == first]
    theirs = [c for c in cmds if c.source != first]
    assert len({c.source for c in theirs}) == 1 and theirs, "one standby took over"
    gap = theirs[0].seq - mine[-1].seq
    assert gap <= 3, f"hand-over took {gap} control periods"
    # No force jump beyond what the move calls for: the hand-over's change of force over
    # its gap is within the largest change of the active controller's own commands over
    # as many periods (one period's change alone was exceeded once under load, 5.47 N
    # against 5.29 N, by a take-over two periods after the last command).
    u = np.array([c.u for c in mine[-200:]])
    steps = np.abs(u[gap:] - u[:-gap]).max()
    assert np.abs(np.subtract(theirs[0].u, mine[-1].u)).max() <= steps + 1e-6
    assert r.event("took_over").source == "controller"
    # Behind or not, the standby stepped every state in order (what makes it bumpless).
    standby = [s for s in r.controller_statuses() if s.standby]
    assert standby and all(s.skipped_states == 0 for s in standby)
    # The move still meets the single-move criteria.
    states = r.states.snapshot()
    assert max(sway_deg(s.x) for s in states) < 16.0
    final = states[-1].x
    assert abs(final[POS][0] - 0.5) < 0.01 and sway_deg(final) < 0.5


@pytest.mark.slow
def test_of_two_standbys_the_one_with_the_smallest_session_id_takes_over(rig, spawn):
    r = rig()
    standbys = [spawn(["controller", "--config", r.path, "--standby"]) for _ in range(2)]
    for standby in standbys:
        standby.wait_for_output("hot standby")
    zids = [re.search(r"session ([0-9a-f]+)", s.output()).group(1) for s in standbys]
    wait_until(
        lambda: sum(1 for s in r.controller_statuses() if s.standby and s.steps > 0) >= 2,
        30.0,
        "both standbys following the states",
    )
    active = r.cmds.snapshot()[-1].source
    r.controller.stop(signal.SIGKILL)
    r.cmds.wait_for(lambda c: c.source != active, 30.0, "a standby's first command")
    first_seq = next(c.seq for c in r.cmds.snapshot() if c.source != active)
    r.wait_sim_time(r.states.snapshot()[-1].t + 0.5)
    after = {c.source for c in r.cmds.snapshot() if c.seq >= first_seq}
    assert after == {min(zids)}, (after, zids)
