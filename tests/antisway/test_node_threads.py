"""A controller node whose thread dies ends, loudly, rather than living on as a node that
looks alive (its liveliness token up) and no longer steps: in-process, on a real Zenoh
session, with one of its threads made to fail."""

from __future__ import annotations

import threading

import pytest

from antisway.bus import free_port
from antisway.config import BusSettings, Config
from antisway.controller_node import ControllerNode
from tests.helpers.live import wait_until


def test_a_thread_that_ends_with_an_exception_ends_the_node(monkeypatch):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = Config(bus=BusSettings(rig=f"threads-{free_port()}", listen=(endpoint,)))
    node = ControllerNode(cfg, None, (), False)
    died: list[BaseException] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: died.append(args.exc_value))

    def broken() -> None:
        raise ZeroDivisionError("a bug in the control path")

    try:
        node.start()
        node._check_threads()  # all alive: nothing to say
        node._cycle = broken
        node._wake.set()
        wait_until(lambda: died, 10.0, "the control thread's exception")
        with pytest.raises(RuntimeError, match="the node's control thread ended"):
            wait_until(lambda: node._check_threads(), 10.0, "the check to raise")
        assert isinstance(died[0], ZeroDivisionError)
    finally:
        node.close()
