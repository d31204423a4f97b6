"""The life of a daemon (``antisway sim``, ``antisway controller``), in one place."""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Protocol

import zenoh

#: Environment variable: a SCHED_FIFO priority (1..99) for the node's process, set
#: before its Zenoh session opens so that every thread inherits it (needs the
#: privilege; without it a warning and normal scheduling). Measured in bench/README.md.
RT_PRIORITY_ENV = "ANTISWAY_RT_PRIORITY"


def _realtime_priority(name: str) -> None:
    value = os.environ.get(RT_PRIORITY_ENV)
    if not value:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(value)))
    except (ValueError, OSError) as exc:
        print(
            f"antisway {name}: {RT_PRIORITY_ENV}={value!r} not applied ({exc}); normal scheduling",
            file=sys.stderr,
        )


class Refused(Exception):
    """The node will not start here; the text says why (exit 2)."""


class Node(Protocol):
    stop: threading.Event

    def run(self) -> None: ...  # until ``stop`` is set

    def close(self) -> None: ...


def serve(name: str, make_node: Callable[[], Node], describe: Callable[[Node], str]) -> int:
    """Build the node, say what it is on stderr, run it until SIGINT or SIGTERM, close it.

    Returns the exit code: 0 after a stop, 2 for a config the node refuses (ValueError)
    or a :class:`Refused` start, 1 if its Zenoh session cannot open.
    """
    _realtime_priority(name)
    try:
        node = make_node()
    except Refused as exc:
        print(f"antisway {name}: refusing to start: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"antisway {name}: bad configuration: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:
        print(f"antisway {name}: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return 1

    def request_stop(signum: int, _frame: object) -> None:
        node.stop.set()

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"antisway {name}: {describe(node)}", file=sys.stderr, flush=True)
    try:
        node.run()
    finally:
        node.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
