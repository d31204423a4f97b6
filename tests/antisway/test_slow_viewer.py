"""A slow viewer slows nobody (issue 21, item 5): a viewer subscribed to every topic of a
rig whose link to the site's router is limited to 50 kB/s (Toxiproxy's ``bandwidth``
toxic, router → viewer) while the rig offers it more than twice that. The crane's loop
(config/hanging.yaml, 50 Hz) runs beside it; windows with the slow viewer subscribed
alternate with windows without it, and the sim's round trips (its status'
``round_trips_us``), the controller's steps and ``missed_deadlines`` and the timeouts of
both are compared. The viewer is a session of this process with shared memory off, as
from another machine (tests/helpers/site.py: ``client_session(remote=True)``).

The measurement in docs/faults.md is this test with more windows:
``ANTISWAY_VIEWER_WINDOWS=8 .venv/bin/pytest -q -p no:xdist -s tests/antisway/test_slow_viewer.py``;
``ANTISWAY_VIEWER_SETS`` adds overrides to every node (e.g. ``controller.telemetry.plan_hz=50``
for a heavier flood).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest
import zenoh

from antisway import bus
from antisway.messages import ControllerStatus, Event, SimStatus
from tests.helpers.live import Collector, wait_until
from tests.helpers.site import HANGING, client_session, site_args
from tests.helpers.toxiproxy import Toxiproxy, toxiproxy_built  # noqa: F401 (a fixture)

pytestmark = [
    pytest.mark.slow,
    pytest.mark.alone,  # it judges the loop's latency on the wall clock
    pytest.mark.usefixtures("toxiproxy_built"),
]

#: Node start-up on a loaded 2-core machine, s.
START_S = 60.0
#: The viewer's link, kB/s (Toxiproxy's KB: 1024 bytes).
LINK_KB_S = 50
#: Windows of each kind (with and without the slow viewer, interleaved), and each
#: window's length in sim statuses (at ``sim.status_hz``: 20 Hz, so 4 s).
WINDOWS = int(os.environ.get("ANTISWAY_VIEWER_WINDOWS", "3"))
WINDOW_STATUSES = 80
#: More overrides for every node (KEY.PATH=VALUE, space-separated).
EXTRA_SETS = tuple(os.environ.get("ANTISWAY_VIEWER_SETS", "").split())
#: The issue's bound on the round trip's p99 with the slow viewer (the median window's):
#: 10 % over without it, plus this much for a machine shared with other work, ms. It
#: guards against the failure (a router held up by the viewer's link stalls every loop
#: for 0.1-5 s); the 10 % itself is judged on more windows (docs/faults.md).
NOISE_MS = 20.0
#: The least share of the steps without the viewer that the loop makes with it.
STEPS_KEPT = 0.9
#: The events that say the loop stalled.
TIMEOUTS = frozenset({("sim", "command_timeout"), ("controller", "state_timeout")})


class ByteCounter:
    """Counts the payload bytes of a session's samples on ``key`` while subscribed."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.session, self.key = session, key
        self.bytes = 0
        self._lock = threading.Lock()
        self._subscriber: zenoh.Subscriber | None = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.bytes += len(sample.payload.to_bytes())

    def subscribe(self) -> None:
        self._subscriber = self.session.declare_subscriber(self.key, self._on_sample)

    def unsubscribe(self) -> None:
        self._subscriber.undeclare()
        self._subscriber = None

    def read(self) -> int:
        with self._lock:
            return self.bytes


@dataclass(frozen=True)
class Window:
    """One measurement window.

    Attributes:
        slow: the slow viewer was subscribed.
        round_trips_ms: the sim's round trips (state put → its command), ms.
        steps: states the controller answered.
        missed: the controller's missed deadlines.
        timeouts: the ``command_timeout`` and ``state_timeout`` events.
        viewer_kb_s: what the viewer received, kB/s (1000 bytes).
        offered_kb_s: what the rig published on all its topics, kB/s.
    """

    slow: bool
    round_trips_ms: list[float]
    steps: int
    missed: int
    timeouts: int
    viewer_kb_s: float
    offered_kb_s: float

    def line(self) -> str:
        rt = np.asarray(self.round_trips_ms)
        latency = (
            f"round trip median {np.median(rt):.2f} ms, p99 {np.percentile(rt, 99):.2f} ms, "
            f"max {rt.max():.1f} ms ({rt.size})"
            if rt.size
            else "no round trip"
        )
        return (
            f"{'slow viewer' if self.slow else 'no viewer  '}: {latency}; {self.steps} steps, "
            f"{self.missed} missed, {self.timeouts} timeouts; "
            f"viewer {self.viewer_kb_s:.0f} kB/s of {self.offered_kb_s:.0f}"
        )


class Site:
    """The router, the sim and the controller (all direct), the test's tool session (also
    direct: statuses, events and the bytes offered) and the viewer behind the proxy."""

    def __init__(self, spawn, rig: str, endpoint: str, proxy_port: int) -> None:
        sets = ("sim.status_hz=20", "controller.telemetry.status_hz=20", *EXTRA_SETS)
        direct = site_args(HANGING, rig, endpoint, sets=sets)
        self.router = spawn(["router", *direct])
        self.router.wait_for_output("listening on", START_S)
        self.sim = spawn(["sim", *direct])
        self.sim.wait_for_output("listening on", START_S)
        self.controller = spawn(["controller", *direct])
        everything = f"antisway/{rig}/**"
        self.tool = client_session(rig, endpoint)
        self.viewer = client_session(rig, f"tcp/127.0.0.1:{proxy_port}", remote=True)
        keys = bus.keys(rig)
        self.sim_statuses = Collector(self.tool, keys.status, SimStatus)
        self.statuses = Collector(self.tool, keys.status, ControllerStatus)
        self.events = Collector(self.tool, keys.events, Event)
        self.offered = ByteCounter(self.tool, everything)
        self.offered.subscribe()
        self.seen = ByteCounter(self.viewer, everything)
        self.statuses.wait_for(lambda s: s.steps > 100, START_S, "the loop running")

    def window(self, slow: bool) -> Window:
        """Measure the next :data:`WINDOW_STATUSES` sim statuses, with the slow viewer
        subscribed (once it has received something) or not."""
        if slow:
            before = self.seen.read()
            self.seen.subscribe()
            wait_until(lambda: self.seen.read() > before, START_S, "the viewer's first sample")
        sims, ctls, events = (
            len(c.snapshot()) for c in (self.sim_statuses, self.statuses, self.events)
        )
        bytes_before = (self.seen.read(), self.offered.read())
        start = time.perf_counter()
        window = wait_until(
            lambda: (
                self.sim_statuses.snapshot()[sims:][:WINDOW_STATUSES]
                if len(self.sim_statuses.snapshot()) >= sims + WINDOW_STATUSES
                else None
            ),
            START_S,
            f"{WINDOW_STATUSES} sim statuses",
        )
        seconds = time.perf_counter() - start
        seen, offered = (
            (now - then) / seconds / 1000
            for now, then in zip((self.seen.read(), self.offered.read()), bytes_before, strict=True)
        )
        if slow:
            self.seen.unsubscribe()
        # the controller's statuses of the window, the one before it included (none: a stall)
        controller = self.statuses.snapshot()[max(ctls - 1, 0) :] or [None]
        kinds = [(e.source, e.kind) for e in self.events.snapshot()[events:]]
        return Window(
            slow=slow,
            round_trips_ms=[r / 1000 for s in window for r in s.round_trips_us],
            steps=growth(controller, "steps"),
            missed=growth(controller, "missed_deadlines"),
            timeouts=sum(kind in TIMEOUTS for kind in kinds),
            viewer_kb_s=seen,
            offered_kb_s=offered,
        )

    def close(self) -> None:
        self.viewer.close()
        self.tool.close()


def growth(statuses: list, counter: str) -> int:
    """How much ``counter`` grew from the first of ``statuses`` to the last (0 for a
    list of one)."""
    return getattr(statuses[-1], counter, 0) - getattr(statuses[0], counter, 0)


@pytest.fixture
def site(spawn, rig, endpoint, tmp_path):
    """A :class:`Site` whose viewer's link is limited to :data:`LINK_KB_S`."""
    with Toxiproxy.start(tmp_path) as proxy:
        port = bus.free_port()
        proxy.proxy("viewer", port, upstream=endpoint.removeprefix("tcp/"))
        proxy.add("viewer", "narrow", "bandwidth", "downstream", rate=LINK_KB_S)
        s = Site(spawn, rig, endpoint, port)
        yield s
        s.close()


def pooled_p99(windows: list[Window]) -> float:
    """The p99 of the round trips of all ``windows`` together, ms (inf for none)."""
    round_trips = [r for w in windows for r in w.round_trips_ms]
    return float(np.percentile(round_trips, 99)) if round_trips else float("inf")


def median_p99(windows: list[Window]) -> float:
    """The median over ``windows`` of each one's round-trip p99, ms (inf for a window
    without round trips): one window's hiccup from other work on the machine moves it
    less than the pooled p99."""
    p99s = [np.percentile(w.round_trips_ms, 99) if w.round_trips_ms else np.inf for w in windows]
    return float(np.median(p99s))


def test_a_viewer_on_a_50_kB_s_link_flooded_with_telemetry_slows_no_control_loop(site):
    windows = []
    for i in range(WINDOWS):
        for slow in (True, False) if i % 2 else (False, True):
            windows.append(site.window(slow))
            print(windows[-1].line())
    slow = [w for w in windows if w.slow]
    fast = [w for w in windows if not w.slow]
    p99_slow, p99_without = median_p99(slow), median_p99(fast)
    print(
        f"round trip p99, median window: {p99_slow:.2f} ms with the slow viewer, "
        f"{p99_without:.2f} ms without; all windows: {pooled_p99(slow):.2f} and "
        f"{pooled_p99(fast):.2f} ms"
    )

    link = LINK_KB_S * 1.024
    for w in slow:  # the viewer was slow and flooded: the rig offered it twice its link
        assert w.viewer_kb_s < 1.2 * link < 0.6 * w.offered_kb_s, w.line()
    steps = [sum(w.steps for w in kind) for kind in (slow, fast)]
    assert steps[0] >= STEPS_KEPT * steps[1], [w.line() for w in windows]
    assert sum(w.missed for w in slow) <= sum(w.missed for w in fast) + 2 * WINDOWS, windows
    assert p99_slow <= 1.1 * p99_without + NOISE_MS
    for proc in (site.router, site.sim, site.controller):
        assert proc.popen.poll() is None, proc.output()
