"""Shared fixtures for tests that run real ``antisway`` processes over real Zenoh sessions.

Every test gets its own free TCP port on 127.0.0.1 and a unique rig name, so tests
can run beside each other and beside a demo. ``write_config`` writes a YAML config
whose ``bus`` section points at them; ``spawn`` starts ``antisway`` commands and
stops every one of them at teardown (SIGTERM, then SIGKILL), also when the test
fails; ``tool_session`` is a plain Zenoh session in the test process connected to
the rig; ``Collector`` gathers one topic's decoded messages.

    def test_x(write_config, spawn, tool_session, bus_keys):
        sim = spawn(["sim", "--config", str(write_config(sim={"mode": "lockstep"}))])
        sim.wait_for_output("listening on")
        states = Collector(tool_session, bus_keys.state, State)
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from antisway import bus
from antisway.config import BusSettings, deep_merge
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


@pytest.fixture
def rig() -> str:
    """A rig name no other test or demo uses."""
    return f"test-{os.getpid()}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def endpoint() -> str:
    """The test's meeting point: a free TCP endpoint on 127.0.0.1."""
    return f"tcp/127.0.0.1:{bus.free_port()}"


@pytest.fixture
def bus_settings(rig: str, endpoint: str) -> BusSettings:
    """The bus settings every process of the test shares."""
    return BusSettings(rig=rig, listen=(endpoint,), connect=(endpoint,))


@pytest.fixture
def bus_keys(rig: str) -> bus.Keys:
    return bus.keys(rig)


@pytest.fixture
def write_config(tmp_path: Path, rig: str, endpoint: str) -> Callable[..., Path]:
    """``write_config(name="config.yaml", **sections) -> Path``: a YAML config on the
    test's rig and endpoint, with ``sections`` (e.g. ``sim={"mode": "lockstep"}``)
    deep-merged over the bus section."""

    def write(name: str = "config.yaml", **sections: Any) -> Path:
        data = deep_merge(
            {"bus": {"rig": rig, "listen": [endpoint], "connect": [endpoint]}}, sections
        )
        path = tmp_path / name
        path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        return path

    return write


class Process:
    """A running ``antisway`` command; stderr goes to a file that the test can read."""

    def __init__(self, args: list[str], stderr_path: Path, cwd: Path) -> None:
        self.args = args
        self.stderr_path = stderr_path
        self._stderr = stderr_path.open("wb")
        self.popen = subprocess.Popen(
            [ANTISWAY, *args],
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=self._stderr,
            stderr=subprocess.STDOUT,
        )

    def output(self) -> str:
        """Everything it has printed (stdout and stderr) so far."""
        return self.stderr_path.read_text(encoding="utf-8", errors="replace")

    def wait_for_output(self, text: str, timeout: float = 30.0) -> None:
        """Wait until ``text`` appears in its output; fail if it exits first."""

        def seen() -> bool:
            if text in self.output():
                return True
            if self.popen.poll() is not None:
                pytest.fail(
                    f"antisway {self.args} exited {self.popen.returncode}:\n{self.output()}"
                )
            return False

        wait_until(seen, timeout, f"{text!r} from antisway {self.args}")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        """Send ``sig`` and wait for the exit code (SIGKILL after ``timeout`` s)."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self._stderr.close()
        return self.popen.returncode


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[[list[str]], Process]]:
    """``spawn(["sim", "--config", path]) -> Process``; every one is stopped at teardown."""
    started: list[Process] = []

    def start(args: list[str]) -> Process:
        name = f"{args[0]}-{len(started)}.log"
        proc = Process([str(a) for a in args], tmp_path / name, tmp_path)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.stop()


@pytest.fixture
def tool_session(bus_settings: BusSettings) -> Iterator[zenoh.Session]:
    """A Zenoh session in the test process, connected to the rig like any tool."""
    session = bus.open_session(bus_settings, listen=False)
    yield session
    session.close()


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
                self.errors.append(str(exc))
                return
            with self._lock:
                self._messages.append(msg)
                self.arrival.append(time.perf_counter())

        self.subscriber = session.declare_subscriber(key, on_sample)

    def snapshot(self) -> list[Any]:
        with self._lock:
            return list(self._messages)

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
