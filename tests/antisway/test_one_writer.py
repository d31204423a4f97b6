"""One writer per rig, on the default open config: a session that answers every state
before the controller does, and with a harsher force, does not move the rig."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from antisway import bus
from antisway.messages import Command, Event, SimStatus, State, Truth, encode
from model import sway_deg
from tests.helpers.live import Collector, wait_alive, wait_until

pytestmark = pytest.mark.slow

WEIGHT = (2.0 + 0.2) * 9.81  # (m_e+m_s) g of the default plant, N


def test_a_third_session_answering_first_is_refused_and_reported(
    spawn, write_config, tool_session, bus_keys
):
    path = write_config(sim={"status_hz": 20.0})
    sim = spawn(["sim", "--config", path])
    sim.wait_for_output("listening on")
    controller = spawn(["controller", "--config", path])
    wait_alive(tool_session, bus_keys.alive_controller)
    events = Collector(tool_session, bus_keys.events, Event)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    bound = statuses.wait_for(
        lambda s: s.controller is not None and s.commands_received > 50, 30.0, "the binding"
    ).controller
    replies = tool_session.liveliness().get(bus_keys.alive_controller, timeout=2.0)
    assert [bus_keys.token_zid(str(r.ok.key_expr)) for r in replies if r.ok] == [bound]

    # The attacker: a plain session answering each state at once with full force along
    # +x, twice: without a source and with its own session id (a forged one is the same).
    me = str(tool_session.info.zid())
    pub = bus.declare_publisher(tool_session, bus_keys.cmd, "cmd")
    answered = []

    def on_state(state: State) -> None:
        for source in ("", me):
            cmd = Command(seq=state.seq, t=state.t, u=(60.0, 0.0, WEIGHT), law="mpc", source=source)
            pub.put(encode(cmd))
        answered.append(state)

    states = Collector(tool_session, bus_keys.truth, Truth)
    _attacker = bus.subscribe(tool_session, bus_keys.state, State, on_state, lambda *_: None)
    wait_until(lambda: len(answered) > 400, 30.0, "2 s of attacking answers")  # 200 Hz
    x = np.array([s.x for s in states.snapshot()])
    assert np.abs(x[:, :3]).max() < 0.01, "the rig moved by more than 1 cm"
    sway = sway_deg(x, 0.5)
    assert sway.max() < 1.0

    foreign = wait_until(
        lambda: [e for e in events.snapshot() if e.kind == "foreign_command"][:2] or None,
        5.0,
        "the foreign_command events",
    )
    last = statuses.wait_for(lambda s: s.commands_foreign >= 2 * 400, 5.0, "the foreign count")
    foreign = [e for e in events.snapshot() if e.kind == "foreign_command"]
    assert len(foreign) == 2, [e.reason for e in foreign]  # once per source, after 800
    assert "(no source)" in foreign[0].reason and me in foreign[1].reason
    assert all(bound in e.reason and e.source == "sim" and e.topic == "cmd" for e in foreign)
    assert last.controller == bound and not last.safe_action and last.fault is None
    assert controller.popen.poll() is None and sim.popen.poll() is None
    assert math.isfinite(last.rate_hz)


FAKE_CONTROLLER = """
import sys, threading
from antisway import bus
from antisway.config import load_config
from antisway.messages import Command, State
cfg = load_config(sys.argv[1])
keys = bus.keys(cfg.bus.rig)
session = bus.open_session(cfg.bus, listen=False)
pub = bus.declare_publisher(session, keys.cmd, "cmd")
def on_state(s):
    bus.publish(pub, Command(seq=s.seq, t=s.t, u=(0.0, 0.0, %r), law="mpc"))
# The token first: then the sim has it before any answer (the answers need the states,
# which need the subscriber declared after it on the same link).
token = bus.declare_controller_token(session, keys)
sub = bus.subscribe(session, keys.state, State, on_state, lambda *_: None)
print("zid", session.info.zid(), flush=True)
threading.Event().wait()
"""


def test_when_the_bound_controller_is_killed_the_next_token_holder_gets_the_rig(
    spawn, write_config, tool_session, bus_keys, tmp_path
):
    """Two controller-like sessions answer every state; the sim applies only the older
    one's. SIGKILL it: its token goes, and the rig is handed to the other at once.

    Each declares its token before it subscribes to the states: answering first made its
    first commands race its token, refused as "no controller token" (a flake under load).
    """
    import signal
    import subprocess
    import sys

    path = write_config(plant={"configuration": "hanging"}, sim={"status_hz": 20.0})
    sim = spawn(["sim", "--config", path])
    sim.wait_for_output("listening on", 60.0)  # starts: generous, a loaded machine is slow
    events = Collector(tool_session, bus_keys.events, Event)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    log = (tmp_path / "a.log").open("w")
    first = subprocess.Popen(
        [sys.executable, "-c", FAKE_CONTROLLER % WEIGHT, str(path)], stdout=log, stderr=log
    )
    try:
        a = statuses.wait_for(
            lambda s: s.controller and s.commands_received > 20, 60, "A"
        ).controller
        me = str(tool_session.info.zid())
        pub = bus.declare_publisher(tool_session, bus_keys.cmd, "cmd")

        def on_state(state: State) -> None:
            bus.publish(pub, Command(seq=state.seq, t=state.t, u=(0.0, 0.0, WEIGHT), law="lqr"))

        _token = bus.declare_controller_token(tool_session, bus_keys)
        _sub = bus.subscribe(tool_session, bus_keys.state, State, on_state, lambda *_: None)
        refused = events.wait_for(
            lambda e: e.kind == "foreign_command" and me in e.reason, 10, "B refused"
        )
        assert "not the oldest" in refused.reason and f"bound to controller {a}" in refused.reason
        foreign = [e.reason for e in events.snapshot() if e.kind == "foreign_command"]
        assert not [r for r in foreign if f"session {a} " in r], foreign  # A's never refused
        first.send_signal(signal.SIGKILL)
        killed = time.perf_counter()
        handed = events.wait_for(lambda e: e.kind == "controller_bound" and me in e.reason, 10, "B")
        handover_ms = (events.arrival[events.snapshot().index(handed)] - killed) * 1e3
        after = statuses.wait_for(lambda s: s.controller == me, 5, "the status naming B")
        n = after.commands_received
        statuses.wait_for(lambda s: s.commands_received > n + 50, 5, "B's commands applied")
        assert a != me
        print(f"\nhandover after SIGKILL of the bound controller: {handover_ms:.1f} ms")
        assert handover_ms < 2000  # generous: a loaded machine; typically a few ms
    finally:
        first.kill()
        first.wait()
        log.close()
