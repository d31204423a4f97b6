"""The life of a daemon (``antisway sim``, ``antisway controller``), in one place.

Garbage collection off the control path: Python's cyclic collector runs when an
allocation crosses its count, wherever that falls, and a controller node's state path
took it there (measured in-process, 4000 states at 200 Hz: a young collection 134–138 µs
once per 160 states, an older one 1.1–1.3 ms once per 1600; the crane's state-to-put p99
2516 µs with them there, 1011 µs with them here, bench/node_phases.py). A node calls
:func:`collect_due` at its safe point,
after a state's answer is out: the collection CPython's own rule would run, a little
before its automatic threshold, so that the automatic one is only the fallback of a
node that gets no states.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import sys
import threading
import time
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


#: At its safe point a node collects once the young generation's count reaches this
#: share of CPython's first threshold (the automatic collection waits for all of it).
SAFE_POINT_SHARE = 0.5
#: The oldest generation is looked at (its objects listed, a few ms) at most this often, s.
FULL_CHECK_S = 60.0
#: The oldest generation's size after its last collection here (None: none yet), and
#: when it was last looked at (time.monotonic(), s).
_oldest_after: list[int | None] = [None]
_oldest_checked = [-math.inf]


def collect_due() -> None:
    """The collection CPython's rule calls for, if any, now (a node's safe point): once
    the young count reaches :data:`SAFE_POINT_SHARE` of its threshold, the oldest
    generation whose count has reached its threshold, the oldest one only if it has
    grown by a quarter since its last collection (CPython's guard against quadratic
    full collections; looked at every :data:`FULL_CHECK_S` at most: listing it took
    milliseconds at every middle collection, and the soak's p99.9 rose by a quarter);
    nothing (a few hundred ns) otherwise."""
    counts, thresholds = gc.get_count(), gc.get_threshold()
    if counts[0] < SAFE_POINT_SHARE * thresholds[0]:
        return
    now = time.monotonic()
    if counts[2] >= thresholds[2] and now - _oldest_checked[0] >= FULL_CHECK_S:
        _oldest_checked[0] = now
        size, after = len(gc.get_objects(2)), _oldest_after[0]
        if after is None or size - after > after / 4:
            gc.collect(2)
            _oldest_after[0] = len(gc.get_objects(2))
            return
    gc.collect(1 if counts[1] >= thresholds[1] else 0)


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
