"""A router that dies: ``kill -9`` of the site's ``antisway router`` and a new one on
the same endpoint. Every node and tool is a client that keeps retrying its endpoint
(every 0.1–0.5 s, :func:`antisway.bus.session_config`), so none needs a restart: the
sim and the tools are back within 2 s of the new router's start, and the rig rebinds to
the controller it had, while a hot standby stays a standby and a tokenless writer
answering every state stays refused throughout. Then a second restart with the active
controller killed while the router is down: the standby takes the rig once its link has
been back ``REJOIN_GRACE_S`` with no controller token."""

from __future__ import annotations

import re
import signal
import socket
import time

import pytest

from antisway import bus
from antisway.controller_node import REJOIN_GRACE_S
from antisway.messages import Command, Event, SimStatus, State, encode
from tests.helpers.live import Collector, wait_alive, wait_until
from tests.helpers.site import HANGING, client_session, site_args

pytestmark = [pytest.mark.slow, pytest.mark.alone]

#: Node start-up on a loaded 2-core machine, s.
START_S = 60.0
#: The issue's bound: every node back this long after the new router listens, s.
RECONNECT_S = 2.0


def first_after(collector: Collector, since: float, accept=lambda m: True) -> float | None:
    """Arrival time (perf_counter, s) of the first message after ``since`` that ``accept``s."""
    pairs = zip(collector.snapshot(), list(collector.arrival), strict=False)
    return next((at for m, at in pairs if at > since and accept(m)), None)


def bindings(log: str) -> list[str]:
    """The sim's ``controller_bound`` lines: the zid it bound to, or ``gone``."""
    found = re.findall(r"controller_bound: (?:the rig is bound to controller (\w+)|.*gone)", log)
    return [zid or "gone" for zid in found]


@pytest.fixture
def clients(rig, endpoint):
    """``clients() -> zenoh.Session``: tools' sessions on the router, closed at teardown."""
    opened = []

    def open_one():
        opened.append(client_session(rig, endpoint))
        return opened[-1]

    yield open_one
    for session in opened:
        session.close()


def restart(router, spawn, site, tool, while_down=lambda: None):
    """SIGKILL ``router``, wait for ``tool`` to notice, call ``while_down()``, start a new
    router on the same endpoint; returns it and when it listened (perf_counter, s)."""
    assert router.stop(signal.SIGKILL) == -signal.SIGKILL
    wait_until(lambda: not list(tool.info.routers_zid()), 10.0, "the tool losing the router")
    while_down()
    restarted = spawn(["router", *site])
    up = wait_until(lambda: accepts(site_endpoint(site)), START_S, "the new router's port")
    restarted.wait_for_output("listening on", START_S)
    return restarted, up


def site_endpoint(site: list[str]) -> tuple[str, int]:
    """The router's listening (host, port) in ``site_args``' arguments."""
    host, port = re.search(r"bus\.listen=\[tcp/([\d.]+):(\d+)\]", " ".join(site)).groups()
    return host, int(port)


def accepts(address: tuple[str, int]) -> float | None:
    """When (perf_counter, s) a TCP connection to ``address`` was accepted, or None."""
    try:
        socket.create_connection(address, timeout=0.5).close()
    except OSError:
        return None
    return time.perf_counter()


def test_a_killed_router_restarted_on_its_endpoint_gets_every_node_back_within_2_s(
    spawn, rig, endpoint, clients
):
    site = site_args(HANGING, rig, endpoint, sets=("sim.status_hz=20",))
    keys = bus.keys(rig)
    router = spawn(["router", *site])
    router.wait_for_output("listening on", START_S)
    sim = spawn(["sim", *site])
    sim.wait_for_output("listening on", START_S)
    controller = spawn(["controller", *site])
    tool = clients()
    statuses = Collector(tool, keys.status, SimStatus)
    bound = statuses.wait_for(
        lambda s: s.controller is not None and s.commands_received > 50, START_S, "the binding"
    ).controller
    standby = spawn(["controller", *site, "--standby"])
    standby.wait_for_output("hot standby", START_S)
    wait_alive(tool, f"antisway/{rig}/alive/standby/*", START_S)

    # A writer without a token, answering every state with full force.
    intruder = clients()
    pub = bus.declare_publisher(intruder, keys.cmd, "cmd")
    _answers = bus.subscribe(
        intruder,
        keys.state,
        State,
        lambda s: pub.put(encode(Command(seq=s.seq, t=s.t, u=(60.0, 0.0, 200.0), law="mpc"))),
        lambda *_: None,
    )
    states = Collector(tool, keys.state, State)
    commands = Collector(tool, keys.cmd, Command)
    events = Collector(tool, keys.events, Event)
    foreign = statuses.wait_for(
        lambda s: s.commands_foreign > 50, 30.0, "refusals"
    ).commands_foreign

    killed = time.perf_counter()
    router, up = restart(router, spawn, site, tool)

    got_state = wait_until(lambda: first_after(states, killed), 10.0, "a state after the restart")
    got_cmd = wait_until(
        lambda: first_after(commands, killed, lambda c: c.source == bound),
        10.0,
        "the bound controller's command after the restart",
    )
    back = {"tool: state": got_state - up, "controller: cmd": got_cmd - up}
    print(f"reconnection after the router's restart, s: {back}")
    assert max(back.values()) <= RECONNECT_S, back

    last = statuses.wait_for(
        lambda s: (
            s.commands_foreign > foreign + 50
            and s.controller == bound
            and s.seq > 0
            and not s.safe_action
        ),
        30.0,
        "the rig bound again, still refusing the intruder",
    )
    assert last.fault is None
    assert set(bindings(sim.output())) <= {bound, "gone"}, sim.output()
    assert bindings(sim.output())[-1] == bound
    assert not [e for e in events.snapshot() if e.kind == "took_over"]
    assert "took_over" not in standby.output(), standby.output()
    assert all(p.popen.poll() is None for p in (sim, controller, standby)), "a node exited"

    # The active controller dies while the router is down: the standby takes over.
    took = len(standby.output())
    router, up = restart(router, spawn, site, tool, lambda: controller.stop(signal.SIGKILL))
    wait_until(lambda: "took_over" in standby.output()[took:], START_S, "the take-over")
    # it waited for the grace (less the node's 0.2 s poll of it) after the new router
    assert time.perf_counter() - up >= REJOIN_GRACE_S - 0.2, standby.output()[took:]
    assert "the link came back" in standby.output()[took:]
    successor = re.search(r"session (\w+)", standby.output())[1]
    statuses.wait_for(
        lambda s: s.controller == successor and s.commands_received > last.commands_received,
        30.0,
        "the rig bound to the standby",
    )
    assert bindings(sim.output())[-1] == successor
