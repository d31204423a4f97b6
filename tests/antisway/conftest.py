"""Shared fixtures for tests that run real ``antisway`` processes over real Zenoh sessions.

Every test gets its own free TCP port on 127.0.0.1 and a unique rig name, so tests
can run beside each other and beside a demo. ``write_config`` writes a YAML config
whose ``bus`` section points at them; ``spawn`` starts ``antisway`` commands and
stops every one of them at teardown (SIGTERM, then SIGKILL), also when the test
fails; ``tool_session`` is a plain Zenoh session in the test process connected to
the rig. The helpers the tests import (``Collector``, ``wait_until``, ...) are in
tests/helpers/live.py.

    def test_x(write_config, spawn, tool_session, bus_keys):
        sim = spawn(["sim", "--config", str(write_config(sim={"mode": "lockstep"}))])
        sim.wait_for_output("listening on")
        states = Collector(tool_session, bus_keys.state, State)
"""

from __future__ import annotations

import os
import signal
import subprocess
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from antisway import bus
from antisway.config import BusSettings, deep_merge
from tests.helpers.live import ANTISWAY, wait_until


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

    def __init__(
        self, args: list[str], stderr_path: Path, cwd: Path, env: dict[str, str] | None = None
    ) -> None:
        self.args = args
        self.stderr_path = stderr_path
        self._stderr = stderr_path.open("wb")
        self.popen = subprocess.Popen(
            [ANTISWAY, *args],
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=self._stderr,
            stderr=subprocess.STDOUT,
            env=None if env is None else {**os.environ, **env},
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
    """``spawn(["sim", "--config", path], env=None) -> Process`` (``env``: variables
    added to this process's environment); every one is stopped at teardown."""
    started: list[Process] = []

    def start(args: list[str], env: dict[str, str] | None = None) -> Process:
        name = f"{args[0]}-{len(started)}.log"
        proc = Process([str(a) for a in args], tmp_path / name, tmp_path, env)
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
