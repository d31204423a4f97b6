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


def test_a_move_whose_planning_fails_is_refused_and_the_planner_goes_on():
    """The planner thread's own guard: a move whose plan raises comes back refused, naming
    why, and the next one is planned (the hoisting crane's planner once raised there, and
    the thread ended without a word)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = Config(bus=BusSettings(rig=f"planner-{free_port()}", listen=(endpoint,)))
    node = ControllerNode(cfg, None, (), False)

    class Move:
        error = None

        def __init__(self, fails: bool):
            self.fails, self.planned = fails, False

        def plan(self) -> None:
            if self.fails:
                raise KeyError("a bug in a planner")
            self.planned = True

    broken, fine = Move(fails=True), Move(fails=False)
    node._handle = lambda item: None  # the control thread's side is not under test
    try:
        node.start()
        node._to_plan.put(("target 1", broken, False))
        node._to_plan.put(("target 2", fine, False))
        wait_until(lambda: fine.planned, 10.0, "the next move's plan")
        assert "its move could not be planned: KeyError('a bug in a planner')" in str(broken.error)
        node._check_threads()  # the planner thread lives on
    finally:
        node.close()
