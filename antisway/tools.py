"""The topic tools: ``antisway echo``, ``antisway target`` and ``antisway record``.

- ``echo [TOPIC ...]`` prints every message of the rig as it arrives, one line each:
  the topic, a space, the decoded message as compact JSON (like ``ros2 topic echo``).
  A payload that is not a valid message prints ``<topic> !invalid <reason>: <payload>``.
  All topics by default; Ctrl-C (or SIGTERM) exits 0.
- ``target X Y Z`` sends the controller one target (m) and returns; it first waits up to
  :data:`MATCH_TIMEOUT_S` (``--wait-s``) for a subscriber of ``target`` (the controller), so the
  message is not lost, and exits 1 if there is none.
- ``record FILE.mcap`` records every topic (:mod:`antisway.recording`) until Ctrl-C.

Exit codes: 0 done, 1 no controller (target) or the session could not open, 2 an
unknown topic.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from antisway import bus
from antisway.config import Config
from antisway.messages import TOPICS, MessageError, Target, decode, encode
from antisway.recording import Recorder

#: How long ``target`` waits for the controller's subscriber, s.
MATCH_TIMEOUT_S = 5.0


def _until_signal(work: Callable[[threading.Event], None]) -> None:
    """Run ``work(stop)`` with SIGINT/SIGTERM setting ``stop``; restores the handlers."""
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        work(stop)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _open(cfg: Config, tool: str, role: bus.Role = "viewer") -> zenoh.Session | None:
    try:
        return bus.open_session(cfg.bus, listen=False, role=role)
    except zenoh.ZError as exc:
        print(f"antisway {tool}: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return None


def echo(cfg: Config, topics: Sequence[str]) -> int:
    """``antisway echo``: print the rig's messages until Ctrl-C; returns the exit code."""
    unknown = [t for t in topics if t not in TOPICS]
    if unknown:
        print(
            f"antisway echo: unknown topic {', '.join(map(repr, unknown))}; "
            f"the topics are {', '.join(TOPICS)}",
            file=sys.stderr,
        )
        return 2
    session = _open(cfg, "echo")
    if session is None:
        return 1
    prefix = f"antisway/{cfg.bus.rig}/"
    lock = threading.Lock()
    broken = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr).removeprefix(prefix)
        payload = sample.payload.to_bytes()
        kind = TOPICS.get(topic)
        if kind is None:
            return
        try:
            line = f"{topic} {encode(decode(kind, payload)).decode()}"
        except MessageError as exc:
            line = f"{topic} !invalid {exc}: {payload[:200].decode('utf-8', 'replace')}"
        with lock:
            try:
                print(line, flush=True)
            except BrokenPipeError:  # e.g. piped into head
                broken.set()

    keys = [prefix + t for t in topics] or [prefix + "**"]

    def work(stop: threading.Event) -> None:
        subscribers = [session.declare_subscriber(k, on_sample) for k in keys]
        print(f"antisway echo: listening on {', '.join(keys)}", file=sys.stderr, flush=True)
        while not stop.wait(0.1) and not broken.is_set():
            pass
        for sub in subscribers:
            sub.undeclare()

    try:
        _until_signal(work)
    finally:
        session.close()
    return 0


def target(cfg: Config, position: Sequence[float], wait_s: float = MATCH_TIMEOUT_S) -> int:
    """``antisway target X Y Z``: publish one target and return; returns the exit code.
    It waits up to ``wait_s`` s for the controller's subscriber (``--wait-s``)."""
    session = _open(cfg, "target", "operator")
    if session is None:
        return 1
    keys = bus.keys(cfg.bus.rig)
    try:
        msg = Target(seq=time.time_ns() // 1000 % 2**53, t=0.0, position=tuple(position))
    except ValueError as exc:
        print(f"antisway target: bad position {list(position)}: {exc}", file=sys.stderr)
        session.close()
        return 2
    try:
        publisher = bus.declare_publisher(session, keys.target, "target")
        give_up = time.monotonic() + wait_s
        while not publisher.matching_status.matching:
            if time.monotonic() > give_up:
                print(
                    f"antisway target: nobody subscribes to {keys.target} after "
                    f"{wait_s:g} s (is the controller running on rig {keys.rig!r}?); "
                    "nothing sent",
                    file=sys.stderr,
                )
                return 1
            time.sleep(0.02)
        publisher.put(encode(msg))
        print(f"antisway target: sent {list(msg.position)} to {keys.target}", file=sys.stderr)
        time.sleep(0.1)  # let the put leave before the session closes
    finally:
        session.close()
    return 0


def record(cfg: Config, path: Path) -> int:
    """``antisway record FILE``: record every topic of the rig until Ctrl-C."""
    session = _open(cfg, "record")
    if session is None:
        return 1
    key = f"antisway/{cfg.bus.rig}/**"
    try:
        recorder = Recorder(path, cfg)
    except OSError as exc:
        session.close()
        print(f"antisway record: cannot write {path}: {exc.strerror or exc}", file=sys.stderr)
        return 1

    def on_sample(sample: zenoh.Sample) -> None:
        recorder.add(str(sample.key_expr), sample.payload.to_bytes())

    def work(stop: threading.Event) -> None:
        sub = session.declare_subscriber(key, on_sample)
        print(f"antisway record: recording {key} to {path}", file=sys.stderr, flush=True)
        while not stop.wait(0.2):
            pass
        sub.undeclare()

    try:
        _until_signal(work)
    finally:
        session.close()
        recorder.close()
    print(f"antisway record: {recorder.count} messages in {path}", file=sys.stderr)
    return 0
