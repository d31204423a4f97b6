"""The access-control matrix of config/secure/router.json5 through a real ``antisway
router``: every role × every topic and message kind (put, subscribe, liveliness token,
query, reply), allowed and denied, each judged on what another session receives.

"Nothing arrived" is always proven by something that did, through the same router:

- a **barrier** is a liveliness query of the session under test, answered by the router
  (every role may ask who is alive): the router has handled everything that session sent
  before it, and whatever it forwarded to that session before the reply has arrived;
- a **canary** is the same kind of message from a role that may send it, sent after the
  barrier: once it has arrived, the denied one would have arrived first.

One router serves the whole module; each role logs in once (``sessions``), and a second
login of each user (``helpers``) puts the canaries and observes, so that no message is
delivered inside one session (a session's own subscribers get its puts locally, without
the router). Every cell uses its own rig name, so no cell sees another's messages.
"""

from __future__ import annotations

import dataclasses
import itertools
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from antisway import bus
from antisway.config import BusSettings, Credential, Credentials, load_config
from tests.antisway.conftest import Process
from tests.helpers.live import wait_until

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
SECURE = REPO / "config" / "secure.yaml"
ROLES = ("sim", "controller", "viewer", "operator")
TOPICS = ("state", "truth", "estimate", "cmd", "target", "reference", "plan", "status", "events")

#: Who may put each topic (router.json5's ingress put rules), and whose canary is used
#: where another role's put is denied (the controller's if not listed).
MAY_PUT = {
    "state": {"sim"},
    "truth": {"sim"},
    "estimate": {"controller"},
    "cmd": {"controller"},
    "target": {"operator"},
    "reference": {"controller"},
    "plan": {"controller"},
    "status": {"sim", "controller"},
    "events": {"sim", "controller"},
}
CANARY = {"state": "sim", "truth": "sim", "status": "sim", "events": "sim", "target": "operator"}
#: Who may subscribe to (and receive) each topic.
MAY_SUBSCRIBE = {
    topic: {"viewer", "operator"}
    | ({"sim", "controller"} if topic == "cmd" else set())  # a standby follows the cmds
    | ({"controller"} if topic in ("state", "target", "status") else set())
    for topic in TOPICS
}
#: The liveliness tokens (under antisway/<rig>/alive/) and who may declare each.
TOKENS = {"sim": {"sim"}, "controller/{zid}": {"controller"}, "view": {"viewer", "operator"}}
TOKEN_CANARY = {"sim": "sim", "controller/{zid}": "controller", "view": "viewer"}

DEADLINE_S = 10.0  # generous: only a failing cell waits that long
_cells = itertools.count()


def payload(cell: str) -> bytes:
    """The one payload of every put here: raw bytes naming the cell. The router does not
    decode payloads, so a topic's schema (e.g. the state's fields) plays no part."""
    return f"acl-matrix {cell}".encode()


class Inbox:
    """The payloads (or liveliness keys) a subscriber received, thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[str] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        """Adds a data sample's payload, or a liveliness sample's ``"PUT <key>"``."""
        data = sample.payload.to_bytes()
        kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
        self.add(data.decode() if data else f"{kind} {sample.key_expr}")

    def add(self, item: str) -> None:
        with self._lock:
            self._items.append(item)

    def items(self) -> list[str]:
        with self._lock:
            return list(self._items)

    def wait_for(self, item: str) -> None:
        wait_until(lambda: item in self.items(), DEADLINE_S, f"{item!r} to arrive")


@dataclasses.dataclass(frozen=True)
class Site:
    bus: BusSettings
    sessions: dict[str, zenoh.Session]  # the sessions under test, one per role
    helpers: dict[str, zenoh.Session]  # a second login of each user: canaries, observers

    def login(self, user: str | None, password_file: Path | None = None) -> zenoh.Session:
        """A client session of the router as ``user`` (default: its password under
        config/secure/), or with no login."""
        if user is None:
            credential = None
        else:
            file = password_file or REPO / "config" / "secure" / f"{user}.password"
            credential = Credential(user, str(file))
        settings = dataclasses.replace(self.bus, credentials=Credentials(viewer=credential))
        return bus.open_session(settings, listen=False, role="viewer")


def barrier(session: zenoh.Session, rig: str) -> None:
    """A round trip of ``session`` through the router (see the module doc)."""
    replies = session.liveliness().get(f"antisway/{rig}/alive/**", timeout=DEADLINE_S)
    list(replies)  # the router's final answer ends it


def new_rig(what: str) -> str:
    return f"acl-{next(_cells)}-{what.replace('/', '-').replace('{zid}', 'z')}"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Iterator[Site]:
    """The secure site's router on a free port, and every role logged in twice."""
    endpoint = f"tcp/127.0.0.1:{bus.free_port()}"
    overrides = [f"bus.listen=[{endpoint}]", f"bus.connect=[{endpoint}]"]
    folder = tmp_path_factory.mktemp("acl")
    sets = [arg for o in overrides for arg in ("--set", o)]
    router = Process(["router", "--config", str(SECURE), *sets], folder / "router.log", folder)
    opened: list[zenoh.Session] = []
    try:
        router.wait_for_output("listening on")
        cfg = load_config(SECURE, overrides)
        site = Site(cfg.bus, {}, {})
        for role in ROLES:
            for table in (site.sessions, site.helpers):
                table[role] = site.login(role)
                opened.append(table[role])
        yield site
    finally:
        for session in opened:
            session.close()
        router.stop()


# -- logins ---------------------------------------------------------------------------
@pytest.mark.parametrize("login", ["no login", "unknown user", "wrong password"])
def test_a_session_without_a_valid_login_cannot_open(site, tmp_path, login):
    wrong = tmp_path / "wrong.password"
    wrong.write_text("not-the-password\n")
    user, file = {
        "no login": (None, None),
        "unknown user": ("intruder", REPO / "config" / "secure" / "viewer.password"),
        "wrong password": ("viewer", wrong),
    }[login]
    with pytest.raises(zenoh.ZError):
        site.login(user, file).close()
    site.login("viewer").close()  # the router is up and takes a valid one


# -- put ------------------------------------------------------------------------------
@pytest.mark.parametrize("topic", TOPICS)
@pytest.mark.parametrize("role", ROLES)
def test_put(site, role, topic):
    """An allowed put reaches a viewer; a denied one does not, while the canary put by a
    role that may put the topic, sent after it, does."""
    rig = new_rig(f"put-{topic}")
    key = f"antisway/{rig}/{topic}"
    observer = Inbox()
    sub = site.helpers["viewer"].declare_subscriber(key, observer)
    barrier(site.helpers["viewer"], rig)  # the router has the subscription
    try:
        sent = payload(f"{role} puts {topic}")
        site.sessions[role].put(key, sent)
        if role in MAY_PUT[topic]:
            observer.wait_for(sent.decode())
            return
        barrier(site.sessions[role], rig)
        canary = payload(f"canary after {role} puts {topic}")
        site.helpers[CANARY.get(topic, "controller")].put(key, canary)
        observer.wait_for(canary.decode())
        assert sent.decode() not in observer.items(), f"{role} may not put {topic}"
    finally:
        sub.undeclare()


# -- subscribe ------------------------------------------------------------------------
@pytest.mark.parametrize("topic", TOPICS)
@pytest.mark.parametrize("role", ROLES)
def test_subscribe(site, role, topic):
    """A put by a role that may put the topic reaches an allowed subscriber, and a
    viewer's beside it; a denied subscriber gets nothing, though the viewer got it."""
    rig = new_rig(f"sub-{topic}")
    key = f"antisway/{rig}/{topic}"
    tested, observer = Inbox(), Inbox()
    subs = [
        site.sessions[role].declare_subscriber(key, tested),
        site.helpers["viewer"].declare_subscriber(key, observer),
    ]
    try:
        barrier(site.sessions[role], rig)
        barrier(site.helpers["viewer"], rig)
        sent = payload(f"{role} subscribes to {topic}")
        site.helpers[CANARY.get(topic, "controller")].put(key, sent)
        observer.wait_for(sent.decode())
        if role in MAY_SUBSCRIBE[topic]:
            tested.wait_for(sent.decode())
            return
        barrier(site.sessions[role], rig)  # it would have had it before this reply
        assert tested.items() == [], f"{role} may not receive {topic}"
    finally:
        for sub in subs:
            sub.undeclare()


# -- liveliness tokens ----------------------------------------------------------------
@pytest.mark.parametrize("token", TOKENS)
@pytest.mark.parametrize("role", ROLES)
def test_liveliness_token(site, role, token):
    """A liveliness subscriber (a viewer's) sees an allowed token; a denied one it does not
    see, while it sees the canary token declared after it (on a sibling rig: the sim's and
    the view's tokens have one key per rig)."""
    rig = new_rig(f"token-{token}")
    alive, canary_alive = f"antisway/{rig}/alive/", f"antisway/{rig}-canary/alive/"
    session = site.sessions[role]
    key = alive + token.format(zid=session.info.zid())
    observer = Inbox()
    liveliness = site.helpers["viewer"].liveliness()
    subs = [liveliness.declare_subscriber(k + "**", observer) for k in (alive, canary_alive)]
    barrier(site.helpers["viewer"], rig)
    declared = session.liveliness().declare_token(key)
    try:
        if role in TOKENS[token]:
            observer.wait_for(f"PUT {key}")
            return
        barrier(session, rig)
        helper = site.helpers[TOKEN_CANARY[token]]
        canary_key = canary_alive + token.format(zid=helper.info.zid())
        canary = helper.liveliness().declare_token(canary_key)
        try:
            observer.wait_for(f"PUT {canary_key}")
            assert f"PUT {key}" not in observer.items(), f"{role} may not declare {token}"
        finally:
            canary.undeclare()
    finally:
        declared.undeclare()
        for sub in subs:
            sub.undeclare()


# -- the controller's reload: query and reply -----------------------------------------
class Served:
    """A queryable on ``key`` that records the queries' payloads and answers ``answer``."""

    def __init__(self, session: zenoh.Session, key: str, answer: str) -> None:
        self.queries = Inbox()

        def on_query(query: zenoh.Query) -> None:
            self.queries.add(query.payload.to_bytes().decode())
            query.reply(key, answer)

        self.queryable = session.declare_queryable(key, on_query)


@pytest.mark.parametrize("role", ROLES)
def test_reload_query(site, role):
    """The controller's reload queryable gets an allowed query and the querier its reply;
    a denied query never reaches it, while the operator's sent after it does and is
    answered."""
    rig = new_rig("query")
    key = f"antisway/{rig}/config/reload"
    served = Served(site.helpers["controller"], key, "ok")
    try:
        barrier(site.helpers["controller"], rig)
        sent = payload(f"{role} queries reload")
        replies = site.sessions[role].get(key, payload=sent, timeout=DEADLINE_S)
        if role == "operator":
            got = [r.ok.payload.to_string() for r in replies if r.ok]
            assert got == ["ok"] and served.queries.items() == [sent.decode()]
            return
        barrier(site.sessions[role], rig)
        canary = payload(f"canary after {role} queries reload")
        answers = list(site.helpers["operator"].get(key, payload=canary, timeout=DEADLINE_S))
        assert [r.ok.payload.to_string() for r in answers if r.ok] == ["ok"]
        assert served.queries.items() == [canary.decode()], f"{role} may not query reload"
        # Nor did a reply come back (Zenoh sends no error reply either: the get just ends).
        assert [r.ok for r in replies if r.ok is not None] == []
    finally:
        served.queryable.undeclare()


@pytest.mark.parametrize("role", ROLES)
def test_reload_reply(site, role):
    """Only the controller may serve the reload: the operator's query gets the replies of
    the allowed queryables (a controller's canary beside the tested one), no other."""
    rig = new_rig("reply")
    key = f"antisway/{rig}/config/reload"
    tested = Served(site.sessions[role], key, f"{role} replies")
    canary = Served(site.helpers["controller"], key, "canary replies")
    try:
        barrier(site.sessions[role], rig)
        barrier(site.helpers["controller"], rig)
        sent = payload(f"query for {role}'s reply")
        replies = site.helpers["operator"].get(
            key,
            payload=sent,
            timeout=DEADLINE_S,
            target=zenoh.QueryTarget.ALL,  # every queryable, each reply kept
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        got = sorted(r.ok.payload.to_string() for r in replies if r.ok)
        if role == "controller":
            assert got == ["canary replies", "controller replies"]
        else:
            assert got == ["canary replies"], f"{role} may not answer the reload"
            assert tested.queries.items() == []  # the query never reached it
    finally:
        tested.queryable.undeclare()
        canary.queryable.undeclare()
