"""The Zenoh bus: sessions, key expressions and typed publish/subscribe helpers.

Topology (measured with real processes, eclipse-zenoh 1.10): the sim node's session
is a **peer listening** on ``bus.listen``, the rig's meeting point. The controller and
the tools open sessions in ``bus.mode`` that **connect** to ``bus.connect``.

- ``peer`` (default): each peer also listens on an ephemeral port, and Zenoh's gossip
  scouting (kept on; multicast scouting is off) tells the peers about each other
  through the sim, so they link directly into a full mesh. A tool then receives the
  controller's messages peer to peer, and keeps receiving them if the sim stops. A
  peer that listens on nothing (gossip cannot reach it) does *not* get them: a peer,
  and even a router, does not forward between peers. The ephemeral port is on the
  connect endpoint's host if that is a loopback address, else on all interfaces.
- ``client``: the session only connects; the sim's peer session routes for its
  clients (checked: a client tool receives a peer's or another client's messages).
  Use it where the extra listening ports of the mesh are unwanted; each message
  then takes one more hop through the sim's process.

- ``topology: router`` (a site): an ``antisway router`` (:mod:`antisway.router`)
  listens on ``bus.listen``, and every session, the sim's included, is a client
  connecting to ``bus.connect``; each logs in with its role's ``bus.credentials``
  (Zenoh ``usrpwd``), and the router's access-control rules decide what each user
  may put, subscribe to and query. See README, "Security and deployment".

Start order does not matter in peer mode (a peer keeps retrying its connect
endpoints); a client fails to open while nothing listens at ``bus.connect``.
A router session is not needed for either. A session that loses its meeting point (a
router killed and restarted on the same endpoint) retries it with the same
``connect/retry`` periods, 0.1 s growing to 0.5 s, and re-declares its subscribers and
tokens: the nodes and tools are back 0.1–0.5 s after the new router listens, none
restarted (tests/antisway/test_router_restart.py).

``state`` and ``cmd`` use congestion control BLOCK, not Zenoh's default DROP: on a
loaded machine DROP loses states in bursts (a put drops when the queue stays full for a
moment; bench/README.md has the numbers), and a lost state or command costs a lockstep
run its determinism. On loopback a put blocks for microseconds.

A router forwards a message with the congestion control it was put with, and a BLOCK
message it cannot queue for one link holds up everything behind it from the same
sender, for every receiver: one viewer on a slow link then stalled the loop of every
rig for up to 5 s (Zenoh's ``wait_before_close``; docs/faults.md has the numbers). So
``antisway router`` (:func:`router_config`) forwards ``state`` and ``cmd`` with DROP
and queues up to :data:`ROUTER_REALTIME_BATCHES` of them per link: a link that keeps up
never loses one (each is its own batch, and a lockstep loop has one in flight), a link
that does not loses those it has no room for, at once
(:data:`ROUTER_WAIT_BEFORE_DROP_US`). Its TCP send buffers are small
(:data:`ROUTER_SEND_BUFFER_BYTES`), so that a slow link's backlog is in those queues. The
nodes' own puts stay BLOCK.

Key expressions are ``antisway/<rig>/<topic>``; payloads are the compact JSON of
:mod:`antisway.messages`, sent with Zenoh encoding ``application/json``.

One writer per rig: the controller's liveliness token is
``antisway/<rig>/alive/controller/<zid>`` (:func:`declare_controller_token`, ``<zid>`` =
``str(session.info.zid())``), and every ``cmd`` carries the same id in ``source``
(:func:`publish` fills it in). The sim applies only the commands whose ``source`` is
the zid of the oldest live controller token.
"""

from __future__ import annotations

import json
import re
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh

from antisway.config import BusSettings, Credential
from antisway.messages import Command, MessageError, decode, encode

#: Who a session is, for its login (``bus.credentials``): the sim, the controller, a
#: read-only tool (viewer) or one that sends targets and reloads (operator).
Role = Literal["sim", "controller", "viewer", "operator"]

#: Topics whose publishers skip batching and get real-time priority: the control loop.
REALTIME_TOPICS = frozenset({"state", "cmd"})

#: The router's TCP send buffer per link, bytes: a link slower than what the router sends
#: it (a viewer on a slow network) backs up into Zenoh's priority queues, where telemetry
#: is dropped and the control topics go first, not into a kernel buffer of megabytes
#: (Linux autotunes up to 4 MiB) where neither happens and its data grows seconds old.
ROUTER_SEND_BUFFER_BYTES = 65536

#: How many ``state``/``cmd`` messages (express: one batch each) the router queues per
#: link before it drops the next one for that link (Zenoh's maximum; its default is 2).
ROUTER_REALTIME_BATCHES = 16

#: How long the router waits for room on a full link before it drops a message it may
#: drop (telemetry; ``state`` and ``cmd`` as it forwards them), µs: none (Zenoh's default
#: is 1 ms). The wait is spent on the link the message came in by, so each message a slow
#: viewer cannot take held up the sender's next one (a ``cmd`` behind the controller's
#: telemetry) for up to 1 ms, a few hundred times a second.
ROUTER_WAIT_BEFORE_DROP_US = 0

#: How often a session retries its connect endpoints: every 0.1–0.5 s, not Zenoh's 1–4 s,
#: so a tool started before the sim hears it within half a second of its start, and a
#: router links again to another within as long of its restart.
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}

_LOOPBACK = re.compile(r"^(?:tcp|udp|quic|tls)/(127\.\d+\.\d+\.\d+|localhost|\[::1\]):\d+$")


@dataclass(frozen=True)
class Keys:
    """The key expressions of one rig (``antisway/<rig>/...``)."""

    rig: str
    state: str
    truth: str
    estimate: str
    cmd: str
    target: str
    reference: str
    plan: str
    status: str
    events: str
    alive_sim: str
    #: Liveliness wildcard matching every controller's token (``.../controller/<zid>``).
    alive_controller: str
    #: Liveliness wildcard matching every node's token.
    alive: str
    #: Queryable: ask the controller to reload its config.
    config_reload: str

    def controller_token(self, zid: str) -> str:
        """The liveliness token of the controller whose Zenoh session id is ``zid``:
        ``antisway/<rig>/alive/controller/<zid>``, the ``source`` its commands carry."""
        return f"antisway/{self.rig}/alive/controller/{zid}"

    def token_zid(self, key: str) -> str:
        """The session id in a controller token's key (empty if the key has none)."""
        prefix = f"antisway/{self.rig}/alive/controller/"
        return key[len(prefix) :] if key.startswith(prefix) else ""

    def topic(self, name: str) -> str:
        """The key of topic ``name`` (one of :data:`antisway.messages.TOPICS`)."""
        return f"antisway/{self.rig}/{name}"


def keys(rig: str) -> Keys:
    """The key expressions of ``rig``."""
    base = f"antisway/{rig}"
    return Keys(
        rig=rig,
        state=f"{base}/state",
        truth=f"{base}/truth",
        estimate=f"{base}/estimate",
        cmd=f"{base}/cmd",
        target=f"{base}/target",
        reference=f"{base}/reference",
        plan=f"{base}/plan",
        status=f"{base}/status",
        events=f"{base}/events",
        alive_sim=f"{base}/alive/sim",
        alive_controller=f"{base}/alive/controller/*",
        alive=f"{base}/alive/**",
        config_reload=f"{base}/config/reload",
    )


def controller_token_key(keys: Keys, session: zenoh.Session) -> str:
    """The liveliness token of a controller on ``session``: ``.../alive/controller/<zid>``."""
    return keys.controller_token(str(session.info.zid()))


def declare_controller_token(session: zenoh.Session, keys: Keys) -> zenoh.LivelinessToken:
    """Declare the controller's liveliness token (:func:`controller_token_key`): from
    now on the sim may bind to this session's commands."""
    return session.liveliness().declare_token(controller_token_key(keys, session))


def session_config(bus: BusSettings, *, listen: bool, role: Role | None = None) -> zenoh.Config:
    """The Zenoh config of a node: ``bus.zenoh_config`` (if any) with ours merged over it.

    ``listen=True`` is the sim's meeting point (peer, listening on ``bus.listen``);
    otherwise ``bus.mode``, connecting to ``bus.connect``. With ``topology: router``
    every session connects as a client (the router is the meeting point). ``role``
    (default: ``sim`` if ``listen``, else ``controller``) picks the login from
    ``bus.credentials``. Raises ``zenoh.ZError`` for a raw config file Zenoh cannot
    read, ValueError for a password file that cannot be read.
    """
    config = zenoh.Config.from_file(bus.zenoh_config) if bus.zenoh_config else zenoh.Config()
    settings: dict[str, Any] = {"scouting/multicast/enabled": False}
    role = role or ("sim" if listen else "controller")
    credential = getattr(bus.credentials, role)
    if credential is not None:
        settings |= {
            "transport/auth/usrpwd/user": credential.user,
            "transport/auth/usrpwd/password": read_password(credential),
        }
    if bus.topology == "router":
        listen = False
    if listen:
        settings |= {
            "mode": "peer",
            "listen/endpoints": list(bus.listen),
            "connect/endpoints": [],
            "scouting/gossip/enabled": True,
        }
    else:
        settings |= {
            "mode": bus.mode,
            "connect/endpoints": list(bus.connect),
            "connect/retry": CONNECT_RETRY,
        }
        if bus.mode == "peer":
            settings |= {
                "listen/endpoints": [_ephemeral_endpoint(bus.connect)],
                "scouting/gossip/enabled": True,
            }
    for key, value in settings.items():
        config.insert_json5(key, json.dumps(value))
    return config


def router_config(bus: BusSettings) -> zenoh.Config:
    """The Zenoh config of ``antisway router``: ``bus.router.zenoh_config`` (access
    control, TLS) with ours merged over it: router mode listening on ``bus.listen`` and
    linking to the routers of ``bus.router.connect`` (logging in as ``bus.router.login``),
    no scouting, ``usrpwd`` authentication against ``bus.router.users_file`` if set, and
    the forwarding that no slow link can stall (module doc): :func:`never_wait_qos`
    appended to the file's ``qos/network`` rules, :data:`ROUTER_REALTIME_BATCHES` and
    :data:`ROUTER_SEND_BUFFER_BYTES`."""
    router = bus.router
    config = zenoh.Config.from_file(router.zenoh_config) if router.zenoh_config else zenoh.Config()
    settings: dict[str, Any] = {
        "mode": "router",
        "listen/endpoints": list(bus.listen),
        "connect/endpoints": list(router.connect),
        "connect/retry": CONNECT_RETRY,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tcp/so_sndbuf": ROUTER_SEND_BUFFER_BYTES,
        "transport/link/tx/queue/size/real_time": ROUTER_REALTIME_BATCHES,
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop": (
            ROUTER_WAIT_BEFORE_DROP_US
        ),
        "qos/network": [*json.loads(config.get_json("qos/network")), never_wait_qos()],
    }
    if router.users_file:
        settings["transport/auth/usrpwd/dictionary_file"] = router.users_file
    if router.login is not None:
        settings |= {
            "transport/auth/usrpwd/user": router.login.user,
            "transport/auth/usrpwd/password": read_password(router.login),
        }
    for key, value in settings.items():
        config.insert_json5(key, json.dumps(value))
    return config


def never_wait_qos() -> dict[str, Any]:
    """The router's ``qos/network`` rule that forwards the control topics
    (:data:`REALTIME_TOPICS`) with congestion control DROP on every link (module doc)."""
    return {
        "id": "antisway_control_never_waits",
        "messages": ["put"],
        "flows": ["egress"],
        "key_exprs": [f"antisway/*/{topic}" for topic in sorted(REALTIME_TOPICS)],
        "overwrite": {"congestion_control": "drop"},
    }


def _ephemeral_endpoint(connect: tuple[str, ...]) -> str:
    """A port-0 endpoint on the (loopback) host of the first connect endpoint."""
    match = _LOOPBACK.match(connect[0]) if connect else None
    return f"tcp/{match.group(1)}:0" if match else "tcp/[::]:0"


def read_password(credential: Credential) -> str:
    """The first line of ``credential.password_file``; ValueError naming the file."""
    try:
        lines = Path(credential.password_file).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        where = credential.password_file
        raise ValueError(f"cannot read the password file {where}: {exc}") from None
    if not lines or not lines[0]:
        raise ValueError(f"the password file {credential.password_file} is empty")
    return lines[0]


def open_session(bus: BusSettings, *, listen: bool, role: Role | None = None) -> zenoh.Session:
    """Open a Zenoh session per :func:`session_config`."""
    return zenoh.open(session_config(bus, listen=listen, role=role))


def declare_publisher(session: zenoh.Session, key: str, topic: str) -> zenoh.Publisher:
    """A JSON publisher on ``key``; for ``state``/``cmd`` express (no batching),
    real-time priority and blocking congestion control (see the module doc)."""
    if topic in REALTIME_TOPICS:
        return session.declare_publisher(
            key,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            express=True,
            priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
    return session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON)


def publish(publisher: zenoh.Publisher, msg: Any) -> None:
    """Encode ``msg`` (a :mod:`antisway.messages` model) and put it; a :class:`Command`
    without a ``source`` gets the publisher's session id (the one-writer binding)."""
    if isinstance(msg, Command) and not msg.source:
        msg = msg.model_copy(update={"source": str(publisher.id.zid)})
    publisher.put(encode(msg))


def subscribe(
    session: zenoh.Session,
    key: str,
    kind: Any,
    on_message: Callable[..., None],
    on_error: Callable[[str, bytes], None],
    arrival: bool = False,
) -> zenoh.Subscriber:
    """Subscribe to ``key``, decoding every sample as ``kind``.

    ``on_message(msg)`` gets each valid message (``arrival``: ``on_message(msg, at)``,
    with ``at`` the callback's start, ``time.perf_counter()`` s, before the decoding);
    ``on_error(reason, payload)`` each payload that is not one. Both run on a Zenoh
    thread; an exception escaping either is printed to stderr and swallowed, so a bad
    message never kills the subscriber.
    """

    def callback(sample: zenoh.Sample) -> None:
        at = time.perf_counter()
        payload = sample.payload.to_bytes()
        try:
            try:
                msg = decode(kind, payload)
            except MessageError as exc:
                on_error(str(exc), payload)
                return
            if arrival:
                on_message(msg, at)
            else:
                on_message(msg)
        except Exception as exc:  # a callback must never raise into Zenoh
            print(f"antisway: error handling a message on {key}: {exc!r}", file=sys.stderr)

    return session.declare_subscriber(key, callback)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and benchmarks that
    need their own meeting point)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
