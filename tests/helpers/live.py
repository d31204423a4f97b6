"""Helpers for tests against live processes over real Zenoh sessions: the ``antisway``
script, waiting on a condition with a deadline, a thread-safe collector of one topic,
waiting for a liveliness token. (The fixtures that start processes and open sessions
are in tests/antisway/conftest.py.)"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from antisway.messages import MessageError, decode

#: The ``antisway`` console script of the interpreter running the tests.
ANTISWAY = str(Path(sys.executable).with_name("antisway"))


def wait_until(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``predicate`` every 10 ms until it is truthy (returned) or fail after ``timeout`` s."""
    give_up = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > give_up:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


class Collector:
    """Collects the messages of one key, decoded as ``kind``; undecodable payloads go
    to ``errors``. Thread-safe reads through :meth:`snapshot`."""

    def __init__(self, session: zenoh.Session, key: str, kind: Any) -> None:
        self._lock = threading.Lock()
        self._messages: list[Any] = []
        self.errors: list[str] = []
        self.arrival: list[float] = []

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = decode(kind, sample.payload.to_bytes())
            except MessageError as exc:
                with self._lock:
                    self.errors.append(str(exc))
                return
            with self._lock:
                self._messages.append(msg)
                self.arrival.append(time.perf_counter())

        self.subscriber = session.declare_subscriber(key, on_sample)

    def snapshot(self) -> list[Any]:
        with self._lock:
            return list(self._messages)

    def by_seq(self, seqs, timeout: float = 10.0) -> list[Any]:
        """The collected messages with these ``seq`` s, in their order (waits for them)."""
        wanted = list(seqs)

        def found():
            got = {m.seq: m for m in self.snapshot()}
            return [got[k] for k in wanted] if all(k in got for k in wanted) else None

        return wait_until(found, timeout, f"the messages of seq {wanted[:3]}…")

    def wait_for(self, predicate: Callable[[Any], bool], timeout: float, what: str) -> Any:
        """The first collected message satisfying ``predicate`` (waits up to ``timeout`` s)."""
        return wait_until(
            lambda: next((m for m in self.snapshot() if predicate(m)), None), timeout, what
        )


def wait_alive(session: zenoh.Session, key: str, timeout: float = 30.0) -> None:
    """Wait until a liveliness token matching ``key`` is visible from ``session``."""

    def alive() -> bool:
        return any(reply.ok is not None for reply in session.liveliness().get(key, timeout=0.5))

    wait_until(alive, timeout, f"liveliness token {key}")
