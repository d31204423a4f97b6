"""Two routers, one site (issue 21, item 4): config/site/cell_a.yaml and cell_b.yaml, on
free ports, with a CA and cell A's certificate (CN ``cell-a``) made here with openssl.
Cell B's router links to cell A's over TLS, logging in as ``cell-b``; each router
enforces config/secure/router.json5, except that cell A's forwards everything to B (a
misconfigured or compromised cell: B must not rely on A's rules). A rig on each (its sim,
which publishes its states with or without a controller); a viewer on cell A sees both
rigs' states. A controller's login on cell A, which A lets put any rig's ``cmd``, answers
every state of cell B's rig: B's router refuses those commands on the link, while the
same commands from a controller's login on cell B reach its sim (counted as foreign:
they carry no controller token)."""

from __future__ import annotations

import json
import shutil
import uuid
from pathlib import Path

import pytest
import zenoh

from antisway import bus
from antisway.config import load_config
from antisway.messages import Command, SimStatus, State, encode
from tests.helpers import ROOT
from tests.helpers.live import Collector, wait_until
from tests.helpers.site import make_certificates

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command"),
]

SITE = ROOT / "config" / "site"
#: Start-up on a loaded 2-core machine, s.
START_S = 60.0
#: Commands the controller's login on cell B sends (one per state).
LOCAL_COMMANDS = 20


def cell_overrides(cell: str, port: int, *extra: str, link: str | None = None) -> list[str]:
    """Overrides of config/site/cell_<cell>.yaml: a rig of its own, the router and its
    nodes on 127.0.0.1:``port``, the router also listening on ``link`` if given (for the
    other cell's router), plus ``extra`` (KEY.PATH=VALUE)."""
    endpoint = f"tcp/127.0.0.1:{port}"
    listen = ", ".join(f'"{e}"' for e in (endpoint, link) if e)
    return [
        f"bus.rig=cell-{cell}-{uuid.uuid4().hex[:8]}",
        f"bus.listen=[{listen}]",
        f"bus.connect=[{endpoint}]",
        *extra,
    ]


def args(cell: str, overrides: list[str]) -> list[str]:
    return [
        "--config",
        str(SITE / f"cell_{cell}.yaml"),
        *(a for o in overrides for a in ("--set", o)),
    ]


def forwarding_everything(folder: Path) -> Path:
    """config/secure/router.json5 with cell A's link rule ``to_cell_b`` widened to every
    key (written to ``folder``): cell A's router forwards anything to cell B's."""
    shipped = zenoh.Config.from_file(str(ROOT / "config" / "secure" / "router.json5"))
    rules = json.loads(shipped.get_json("access_control"))
    for rule in rules["rules"]:
        if rule["id"] == "to_cell_b":
            rule["key_exprs"] = ["antisway/**"]
    path = folder / "cell_a_forwards_everything.json5"
    path.write_text(json.dumps({"access_control": rules}), encoding="utf-8")
    return path


class Answerer:
    """A session that answers every state of a rig with a full-force command."""

    def __init__(self, session, keys: bus.Keys, limit: int | None = None) -> None:
        self.sent = 0
        self.publisher = bus.declare_publisher(session, keys.cmd, "cmd")

        def answer(state: State) -> None:
            if limit is None or self.sent < limit:
                self.sent += 1
                command = Command(seq=state.seq, t=state.t, u=(10.0, 0.0, 20.0), law="mpc")
                self.publisher.put(encode(command))

        self.subscriber = bus.subscribe(session, keys.state, State, answer, lambda *_: None)


def test_a_viewer_on_one_cell_sees_both_and_the_far_router_refuses_the_link_commands(
    spawn, tmp_path
):
    certs = make_certificates(tmp_path, name="cell-a")
    port_a, link_port, port_b = (bus.free_port() for _ in range(3))
    tls = ";".join(
        f"listen_{what}_file={certs[f'router.{ext}']}"
        for what, ext in (("certificate", "pem"), ("private_key", "key"))
    )
    a = cell_overrides(
        "a",
        port_a,
        f"bus.router.zenoh_config={forwarding_everything(tmp_path)}",
        link=f"tls/localhost:{link_port}#{tls}",
    )
    link = f"tls/localhost:{link_port}#root_ca_certificate_file={certs['ca.pem']}"
    b = cell_overrides("b", port_b, f'bus.router.connect=["{link}"]')
    cfg_a, cfg_b = load_config(SITE / "cell_a.yaml", a), load_config(SITE / "cell_b.yaml", b)
    for cell, overrides in (("a", a), ("b", b)):
        router = spawn(["router", *args(cell, overrides)])
        router.wait_for_output("listening on", START_S)
        spawn(["sim", *args(cell, overrides)]).wait_for_output("listening on", START_S)

    viewer = bus.open_session(cfg_a.bus, listen=False, role="viewer")
    keys_a, keys_b = bus.keys(cfg_a.bus.rig), bus.keys(cfg_b.bus.rig)
    states_a = Collector(viewer, keys_a.state, State)
    states_b = Collector(viewer, keys_b.state, State)
    statuses_b = Collector(viewer, keys_b.status, SimStatus)
    wait_until(lambda: len(states_a.snapshot()) > 10, START_S, "cell A's states on cell A")
    wait_until(lambda: len(states_b.snapshot()) > 10, START_S, "cell B's states on cell A")

    far = bus.open_session(cfg_a.bus, listen=False, role="controller")
    from_a = Answerer(far, keys_b)
    wait_until(lambda: from_a.sent > 50, START_S, "cell A's controller login answering B's rig")
    near = bus.open_session(cfg_b.bus, listen=False, role="controller")
    from_b = Answerer(near, keys_b, limit=LOCAL_COMMANDS)
    wait_until(lambda: from_b.sent == LOCAL_COMMANDS, START_S, "cell B's controller login")
    after = len(statuses_b.snapshot())
    last = statuses_b.wait_for(
        lambda s: s.commands_foreign >= LOCAL_COMMANDS and from_a.sent > 2 * LOCAL_COMMANDS,
        START_S,
        "cell B's commands refused as foreign",
    )
    # Ten statuses later (0.5 s of A's commands still arriving), still only B's.
    wait_until(lambda: len(statuses_b.snapshot()) > after + 10, START_S, "more statuses")
    final = statuses_b.snapshot()[-1]
    print(f"from cell A: {from_a.sent} commands, from cell B: {from_b.sent}; cell B's sim: {final}")
    assert last.commands_foreign == final.commands_foreign == LOCAL_COMMANDS
    assert final.commands_received == final.commands_late == final.commands_rejected == 0
    for session in (far, near, viewer):
        session.close()
