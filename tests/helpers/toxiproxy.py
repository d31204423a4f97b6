"""Toxiproxy (Shopify's fault-injecting TCP proxy) for tests over real links: the
server the Makefile builds (``make toxiproxy``: ``.venv/toxiproxy/server``), started on
a free port of 127.0.0.1 and driven through its HTTP API.

    with Toxiproxy.start(tmp_path) as tp:
        tp.proxy("ctl", listen_port, upstream="127.0.0.1:7447")
        tp.add("ctl", "cut", "timeout", "upstream", timeout=0)   # a partition
        tp.remove("ctl", "cut")                                    # healed
"""

from __future__ import annotations

import json
import subprocess
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from antisway.bus import free_port
from tests.helpers import ROOT
from tests.helpers.live import wait_until

#: The binary ``make toxiproxy`` builds.
SERVER = ROOT / ".venv" / "toxiproxy" / "server"


@pytest.fixture
def toxiproxy_built() -> None:
    """Fail, not skip, without the proxy: ``make test`` builds it (a check that never
    runs in CI is none). Import it into a test module and use it there."""
    if not SERVER.exists():
        pytest.fail(f"no Toxiproxy at {SERVER}: run `make toxiproxy` (make test does)")


class Toxiproxy:
    """A running Toxiproxy server; :meth:`close` stops it (SIGTERM, then SIGKILL)."""

    def __init__(self, popen: subprocess.Popen, port: int, log: Path) -> None:
        self.popen = popen
        self.api = f"http://127.0.0.1:{port}"
        self.log = log

    @classmethod
    def start(cls, directory: Path, timeout: float = 30.0) -> Toxiproxy:
        """Start the server (its log in ``directory/toxiproxy.log``) and wait for its API."""
        port = free_port()
        log = directory / "toxiproxy.log"
        with log.open("wb") as out:
            popen = subprocess.Popen(
                [str(SERVER), "-host", "127.0.0.1", "-port", str(port)],
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        server = cls(popen, port, log)
        wait_until(server._answers, timeout, f"Toxiproxy's API on port {port}")
        return server

    def __enter__(self) -> Toxiproxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _answers(self) -> bool:
        try:
            self._call("GET", "/version")
        except (urllib.error.URLError, ConnectionError):
            return False
        return True

    def _call(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(self.api + path, data=data, method=method)
        request.add_header("Content-Type", "application/json")
        with urllib.request.urlopen(request, timeout=10.0) as response:
            text = response.read()
        return json.loads(text) if text.strip().startswith((b"{", b"[")) else text

    def proxy(self, name: str, listen_port: int, upstream: str) -> None:
        """A proxy ``name`` from 127.0.0.1:``listen_port`` to ``upstream`` (HOST:PORT)."""
        self._call(
            "POST",
            "/proxies",
            {"name": name, "listen": f"127.0.0.1:{listen_port}", "upstream": upstream},
        )

    def add(self, proxy: str, toxic: str, kind: str, stream: str, **attributes: float) -> None:
        """Toxic ``toxic`` of type ``kind`` (``latency``, ``bandwidth``, ``timeout``,
        ``reset_peer``, ...) on ``stream`` (``upstream``: towards the upstream server;
        ``downstream``: towards the client) of ``proxy``, with its ``attributes``."""
        body = {"name": toxic, "type": kind, "stream": stream, "attributes": attributes}
        self._call("POST", f"/proxies/{proxy}/toxics", body)

    def remove(self, proxy: str, toxic: str) -> None:
        """Heal: remove toxic ``toxic`` of ``proxy``."""
        self._call("DELETE", f"/proxies/{proxy}/toxics/{toxic}")

    def close(self) -> None:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(10.0)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
