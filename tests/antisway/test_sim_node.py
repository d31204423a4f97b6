"""The sim node as a real process on a real Zenoh bus, driven from the test process."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
import zenoh

from antisway import bus
from antisway.config import load_config
from antisway.messages import Command, Event, SimStatus, State, Truth, encode
from model import POS, VEL, sway_deg
from sim import Simulator
from tests.helpers.live import Collector, wait_alive, wait_until

pytestmark = pytest.mark.slow

WEIGHT = (2.0 + 0.2) * 9.81  # (m_e+m_s) g of the default plant, N


def command(seq: int, u, source: str, law: str = "mpc", mode: str = "force") -> bytes:
    """A command payload from session ``source`` (the zid the sim binds to)."""
    return encode(Command(seq=seq, t=0.0, u=u, law=law, source=source, mode=mode))


def zid(session: zenoh.Session) -> str:
    return str(session.info.zid())


class LockstepController:
    """Answers every state the sim publishes with ``answer(state) -> [payload, ...]``
    (sent in order on ``cmd``) and stops answering after ``steps`` states. Declares
    the controller's liveliness token, which binds the sim to this session and lets a
    lockstep sim start."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: bus.Keys,
        answer: Callable[[State], list[bytes]],
        steps: int,
    ) -> None:
        self.states: list[State] = []
        self.done = threading.Event()
        self.truths = Collector(session, keys.truth, Truth)  # what the sim says it did
        self._pub = bus.declare_publisher(session, keys.cmd, "cmd")

        def on_state(state: State) -> None:
            if len(self.states) >= steps:
                return
            self.states.append(state)
            for payload in answer(state):
                self._pub.put(payload)
            if len(self.states) == steps:
                self.done.set()

        self._sub = bus.subscribe(session, keys.state, State, on_state, lambda *_: None)
        self._token = bus.declare_controller_token(session, keys)

    def wait(self, timeout: float) -> list[State]:
        assert self.done.wait(timeout), f"only {len(self.states)} states arrived in {timeout} s"
        return self.states

    def truth(self, states: list[State]) -> list[Truth]:
        """The truths published beside ``states`` (same seqs, same order)."""
        return self.truths.by_seq(s.seq for s in states)


def start_sim(spawn, write_config, **sections):
    path = write_config(**sections)
    proc = spawn(["sim", "--config", path])
    proc.wait_for_output("listening on")
    return proc, load_config(path)


def test_realtime_publishes_consecutive_states_at_the_configured_rate(
    spawn, write_config, tool_session, bus_keys
):
    sim, cfg = start_sim(spawn, write_config, sim={"rate_hz": 100.0, "status_hz": 5.0})
    states = Collector(tool_session, bus_keys.state, State)
    truths = Collector(tool_session, bus_keys.truth, Truth)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    first = states.wait_for(lambda s: True, 10.0, "the first state")
    states.wait_for(lambda s: s.seq >= first.seq + 200, 30.0, "2 s of states")
    statuses.wait_for(lambda s: s.rate_hz > 0, 10.0, "a status with a rate")
    got, arrival = states.snapshot(), list(states.arrival)

    seqs = [s.seq for s in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "states lost or reordered"
    assert all(s.t == pytest.approx(s.seq * cfg.sim_dt) for s in got)
    # Paced by the wall clock: never faster than 100 Hz (a slower stretch on a loaded
    # machine is the schedule's overruns, tested in test_sim_pacing.py). The arrivals
    # may bunch by a delivery delay, hence the slack.
    assert arrival[-1] - arrival[0] >= (len(got) - 1) * cfg.sim_dt - 0.25
    last = statuses.snapshot()[-1]
    assert last.mode == "realtime" and 0 < last.rate_hz <= 100.0 * 1.1
    # No controller: the safe action holds the end-effector (gravity compensated).
    assert last.safe_action and last.commands_received == 0
    assert np.allclose(truths.by_seq([got[-1].seq])[0].x, 0.0, atol=1e-9)
    assert sim.stop() == 0


def test_realtime_timeout_applies_the_safe_action_and_reports_it_once(
    spawn, write_config, tool_session, bus_keys
):
    start_sim(spawn, write_config, sim={"rate_hz": 100.0, "status_hz": 20.0})
    events = Collector(tool_session, bus_keys.events, Event)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    pub = bus.declare_publisher(tool_session, bus_keys.cmd, "cmd")
    _token = bus.declare_controller_token(tool_session, bus_keys)
    answering = threading.Event()
    answering.set()

    def on_state(state: State) -> None:
        if answering.is_set():
            pub.put(command(state.seq, [0.0, 0.0, WEIGHT], zid(tool_session)))

    _sub = bus.subscribe(tool_session, bus_keys.state, State, on_state, lambda *_: None)
    statuses.wait_for(lambda s: not s.safe_action, 10.0, "commands taking over")
    answering.clear()
    statuses.wait_for(lambda s: s.safe_action and s.commands_received > 0, 5.0, "the timeout")
    n = len(statuses.snapshot())
    wait_until(lambda: len(statuses.snapshot()) >= n + 10, 10.0, "0.5 s more of status")
    timeouts = [e for e in events.snapshot() if e.kind == "command_timeout"]
    assert len(timeouts) == 1, "one event per timeout episode"
    answering.set()
    n = len(statuses.snapshot())
    wait_until(
        lambda: any(not s.safe_action for s in statuses.snapshot()[n:]), 5.0, "commands back"
    )


def lockstep_states(spawn, write_config, tool_session, bus_keys, forces) -> list[State]:
    sim, _ = start_sim(
        spawn,
        write_config,
        plant={"configuration": "hanging"},
        sim={
            "mode": "lockstep",
            "seed": 7,
            "noise": {"force": [0.5, 0.5, 0.5]},
            "command_timeout_s": 2.0,
        },
    )
    controller = LockstepController(
        tool_session,
        bus_keys,
        lambda s: [command(s.seq, forces[s.seq], zid(tool_session))],
        len(forces),
    )
    states = controller.wait(30.0)
    truths = controller.truth(states)
    sim.stop()
    return states, truths


def test_lockstep_is_deterministic(spawn, write_config, tool_session, bus_keys):
    k = np.arange(150)
    forces = np.stack([3 * np.sin(0.1 * k), 2 * np.cos(0.07 * k), WEIGHT + np.sin(0.2 * k)], 1)
    first, truth_1 = lockstep_states(spawn, write_config, tool_session, bus_keys, forces.tolist())
    second, truth_2 = lockstep_states(spawn, write_config, tool_session, bus_keys, forces.tolist())
    assert [s.seq for s in first] == list(range(150))
    assert first == second  # the samples, bit-identical (the sensors' noise is seeded)
    assert [s.x for s in truth_1] == [s.x for s in truth_2]  # bit-identical floats
    assert truth_1[-1].x != truth_1[0].x  # it moved: the comparison means something


def test_bad_commands_are_reported_and_never_reach_the_plant(
    spawn, write_config, tool_session, bus_keys
):
    good = [0.0, 0.0, WEIGHT]
    me = zid(tool_session)
    bad = {  # state seq -> (payload sent before the good answer, text the reason names)
        3: (b"not json", "Invalid JSON"),
        5: (b'{"v":1,"seq":5,"t":0,"u":[1,"2",3],"law":"mpc"}', "u.1"),
        7: (b'{"v":1,"seq":7,"t":0,"u":[1,NaN,3],"law":"mpc"}', "finite"),
        9: (b'{"v":1,"seq":9,"t":0,"u":[1,2],"law":"mpc"}', "at least 3"),
        11: (b'{"v":1,"seq":11,"t":0,"u":[1,2,3],"law":"mpc","gain":2}', "gain"),
        13: (command(12, [30.0, 0.0, WEIGHT], me), "answers state 12"),  # stale
        15: (command(40, [30.0, 0.0, WEIGHT], me), "answers state 40"),  # future
        17: (command(17, [0.1, 0.0, 0.0], me, mode="speed"), "speed setpoints, m/s"),
    }
    huge = 20  # answered with 1e308 N on x: valid, saturated at force_max[x]

    def answer(state: State) -> list[bytes]:
        if state.seq == huge:
            return [command(state.seq, [1e308, 0.0, WEIGHT], me)]
        first = [bad[state.seq][0]] if state.seq in bad else []
        return [*first, command(state.seq, good, me)]

    path = write_config(sim={"mode": "lockstep", "command_timeout_s": 2.0, "status_hz": 20.0})
    sim = spawn(["sim", "--config", path])
    sim.wait_for_output("listening on")
    events = Collector(tool_session, bus_keys.events, Event)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    controller = LockstepController(tool_session, bus_keys, answer, 40)
    states = controller.truth(controller.wait(30.0))

    # The plant saw exactly the good commands: replay them here, bit for bit.
    cfg = load_config(path)
    replica = Simulator(cfg.truth, cfg.sim, cfg.sim_dt, cfg.sim_sensors)
    for state in states:
        assert state.x == tuple(replica.state.tolist()), f"state {state.seq}"
        if state.seq == huge:
            replica.step([cfg.sim.actuator.force_max[0], 0.0, WEIGHT])
            expected = replica.state
        else:
            replica.step(good)
    assert states[huge + 1].x == tuple(expected.tolist())
    assert all(math.isfinite(v) for s in states for v in s.x)
    assert states[huge + 1].x[VEL][0] > 0  # pushed along +x

    reported = wait_until(
        lambda: (
            len(bad_events := [e for e in events.snapshot() if e.kind == "bad_message"]) >= len(bad)
            and bad_events
        ),
        5.0,
        "an event per bad command",
    )
    assert len(reported) == len(bad)
    for event, (_, text) in zip(reported, bad.values(), strict=True):
        assert event.source == "sim" and event.topic == "cmd"
        assert text in event.reason, event.reason
    # A status from after the last answered state: one from mid-run may predate a count.
    last = statuses.wait_for(lambda s: s.t >= states[-1].t, 5.0, "a status after the run")
    assert last.commands_late == 2  # the stale and the future answer
    assert last.commands_rejected == 6  # the five malformed, the speed setpoints
    assert last.fault is None and not last.safe_action


def test_a_fall_is_detected_and_reported(spawn, write_config, tool_session, bus_keys):
    fault_deg = 30.0
    path = write_config(
        sim={
            "mode": "lockstep",
            "fault_angle_deg": fault_deg,
            "initial_state": [0, 0, 0, 0, 0, 0, 0.02, 0, 0, 0],
            "command_timeout_s": 2.0,
        }
    )
    sim = spawn(["sim", "--config", path])
    sim.wait_for_output("listening on")
    events = Collector(tool_session, bus_keys.events, Event)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    controller = LockstepController(
        tool_session,
        bus_keys,
        lambda s: [command(s.seq, [0.0, 0.0, WEIGHT], zid(tool_session))],
        1000,
    )
    fault = events.wait_for(lambda e: e.kind == "fault", 30.0, "the fault event")
    assert fault.source == "sim" and "fall" in fault.reason

    def angle(state: Truth) -> float:
        return float(sway_deg(state.x, 0.5))

    def first_frozen() -> list[Truth]:
        frozen = [s for s in controller.truths.snapshot() if s.fault == "fall"]
        return frozen[:3] if len(frozen) >= 3 else []

    frozen = wait_until(first_frozen, 5.0, "three frozen states")
    good = [s for s in controller.truths.snapshot() if s.fault is None]
    assert good[-1].seq + 1 == frozen[0].seq
    assert [s.x for s in frozen] == [good[-1].x] * len(frozen)  # frozen at the last good state
    assert 0.8 * fault_deg < angle(good[-1]) <= fault_deg  # it fell, and was caught in time
    assert frozen[-1].seq > frozen[0].seq  # the node keeps stepping and publishing
    status = statuses.wait_for(lambda s: s.fault is not None, 5.0, "a status with the fault")
    assert status.fault.kind == "fall"
    n = len(statuses.snapshot())
    wait_until(lambda: len(statuses.snapshot()) >= n + 3, 10.0, "three more statuses")
    assert sum(e.kind == "fault" for e in events.snapshot()) == 1


def test_sigterm_stops_cleanly(spawn, write_config, tool_session, bus_keys):
    sim, _ = start_sim(spawn, write_config, sim={"status_hz": 0.2})
    samples: list[tuple[str, zenoh.SampleKind]] = []
    _alive = tool_session.liveliness().declare_subscriber(
        bus_keys.alive, lambda s: samples.append((str(s.key_expr), s.kind)), history=True
    )
    wait_alive(tool_session, bus_keys.alive_sim)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    states = Collector(tool_session, bus_keys.truth, Truth)
    states.wait_for(lambda s: True, 10.0, "a state")
    before = len(statuses.snapshot())
    signalled = time.perf_counter()
    assert sim.stop(signal.SIGTERM) == 0, sim.output()
    wait_until(lambda: (bus_keys.alive_sim, zenoh.SampleKind.DELETE) in samples, 5.0, "the DELETE")
    final = wait_until(lambda: statuses.snapshot()[before:], 2.0, "the final status")
    assert len(final) == 1 and statuses.arrival[-1] > signalled
    assert final[0].mode == "realtime"
    assert json.loads(final[0].model_dump_json())["node"] == "sim"


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_a_tool_hears_the_controller_through_the_sims_meeting_point(
    spawn, write_config, bus_settings, bus_keys, mode
):
    """bus.py's topology: two sessions that only connect to the sim's endpoint reach
    each other (peers by gossip into a mesh, clients routed by the sim's peer)."""
    start_sim(spawn, write_config)
    settings = dataclasses.replace(bus_settings, mode=mode)
    controller = bus.open_session(settings, listen=False)
    tool = bus.open_session(settings, listen=False)
    try:
        heard = Collector(tool, bus_keys.events, Event)
        pub = bus.declare_publisher(controller, bus_keys.events, "events")
        event = Event(seq=0, t=0.0, source="controller", kind="target_rejected", reason="x")

        def heard_it() -> bool:
            bus.publish(pub, event)
            return any(e.source == "controller" for e in heard.snapshot())

        wait_until(heard_it, 10.0, f"the tool hearing the controller ({mode})")
    finally:
        tool.close()
        controller.close()


def test_a_command_beyond_travel_max_ends_at_the_end_stop(
    spawn, write_config, tool_session, bus_keys
):
    """Full force along +x from the bound controller: the sim stops at its end stop with
    a travel_limit fault instead of running away."""
    path = write_config(
        plant={"configuration": "hanging"},
        sim={"mode": "lockstep", "command_timeout_s": 2.0, "travel_max": [0.4, 1.0, 1.0]},
    )
    sim = spawn(["sim", "--config", path])
    sim.wait_for_output("listening on")
    events = Collector(tool_session, bus_keys.events, Event)
    controller = LockstepController(
        tool_session,
        bus_keys,
        lambda s: [command(s.seq, [60.0, 0.0, WEIGHT], zid(tool_session))],
        400,
    )
    states = controller.truth(controller.wait(30.0))
    fault = events.wait_for(lambda e: e.kind == "fault", 5.0, "the fault event")
    assert "travel_limit" in fault.reason and "x end stop" in fault.reason
    assert max(s.x[POS][0] for s in states) == pytest.approx(0.4)
    assert states[-1].fault == "travel_limit" and states[-1].x[VEL][0] == 0.0
