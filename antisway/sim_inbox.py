"""The sim node's command inbox: which commands reach the plant, and when.

It is the part of the sim node (:mod:`antisway.sim_node`) that decides about each
command — the one-writer binding (foreign commands), lateness, the simulated link's
drops and delay — apart from the node's loop and its Zenoh plumbing, so that it can
be tested on its own (tests/antisway/test_sim_inbox.py) and the node stays short.
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from antisway.messages import MAX_ROUND_TRIPS, Command
from sim.settings import LinkSettings

#: The newest states' put times kept for the round trips: commands answer one of these.
SENT_KEPT = 256


class PlannedForces:
    """A command's forces by period: ``u`` for the period that starts at state
    ``first_seq`` (the answered state's seq plus the link's delay the controller
    compensated, ``Command.delay_steps``),
    then its ``ahead`` ones, the last held after them (:class:`Command`).

    Args:
        cmd: the command.
    """

    def __init__(self, cmd: Command) -> None:
        self.first_seq = cmd.seq + cmd.delay_steps
        self.forces = np.array([cmd.u, *cmd.ahead], dtype=float)  # (1 + len(ahead), 3)

    def at(self, seq: int) -> np.ndarray:
        """The force (3,) N for the period that starts at state ``seq``: ``u`` up to its
        own period, a planned one after it, the last planned one past them."""
        i = min(max(seq - self.first_seq, 0), len(self.forces) - 1)
        return self.forces[i]


class CommandInbox:
    """The command inbox, filled from the Zenoh thread and read by the step loop.

    It holds the one-writer binding: ``controllers`` are the session ids of the live
    controller tokens in the order they appeared, and the rig is bound to the first;
    a command whose ``source`` is another is *foreign* (counted, each source reported
    once). It also plays the link faults (``sim.link``): a share of the accepted
    commands is dropped (seeded), and each is delayed (realtime: by ``delay_s`` of wall
    time; lockstep: by ``round(delay_s / dt)`` whole steps, holding the safe action
    at first).

    Attributes (guarded by ``lock``):
        published: seq of the last published state (see :meth:`sent`).
        round_trips_us: the accepted commands' round trips since the last
            :meth:`take_round_trips`: the state's put → the command's arrival, µs.
        latest_seq: seq of the newest command accepted (-1 = none yet).
        current: the newest command delivered to the plant's side of the link whose
            first period has come, as its :class:`PlannedForces` (None = none yet); the
            ones delivered before their first period wait for it.
        current_at: when the newest command was delivered (perf_counter, s).
    """

    def __init__(
        self, lockstep: bool, max_age_steps: int, link: LinkSettings, dt: float, seed: int
    ) -> None:
        self.lockstep = lockstep
        self.max_age_steps = max_age_steps
        self.lock = threading.Lock()
        self.arrived = threading.Event()
        self.published = -1
        self.round_trips_us: list[float] = []
        self._sent: deque[tuple[int, float]] = deque(maxlen=SENT_KEPT)  # (seq, put time)
        self.latest_seq = -1
        self.current: PlannedForces | None = None
        self.current_at = 0.0
        self._waiting: deque[PlannedForces] = deque(maxlen=SENT_KEPT)  # delivered, not due
        self.received = 0
        self.rejected = 0
        self.late = 0
        self.foreign = 0
        self.dropped = 0
        self.controllers: list[str] = []
        self._foreign_sources: set[str] = set()
        self._drop = link.drop
        self._delay_s = 0.0 if lockstep else link.delay_s
        self._in_flight: deque[tuple[float, PlannedForces]] = deque()  # (due, forces)
        self._fifo: deque[PlannedForces | None] = deque(
            [None] * (round(link.delay_s / dt) if lockstep else 0)
        )
        # The fourth stream of the sim's seed: the Simulator spawns the first three.
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[3])

    @property
    def bound(self) -> str | None:
        """The session id of the controller the rig is bound to (call under ``lock``)."""
        return self.controllers[0] if self.controllers else None

    def token(self, zid: str, alive: bool) -> tuple[str | None, str | None]:
        """A controller token appeared or went; returns the binding (before, after)."""
        with self.lock:
            before = self.bound
            if alive and zid not in self.controllers:
                self.controllers.append(zid)
            elif not alive and zid in self.controllers:
                self.controllers.remove(zid)
            return before, self.bound

    def offer(self, cmd: Command, arrived: float | None = None) -> tuple[str, str | None] | None:
        """Take ``cmd`` (its sample arrived at ``arrived``, perf_counter s; default now)
        if it is the bound controller's and answers an acceptable state.

        Returns None if taken (or dropped by the link), else ``(kind, reason)``: kind
        ``foreign`` or ``late``; a None reason is not worth reporting again.
        """
        with self.lock:
            bound = self.bound
            if cmd.source != bound:
                self.foreign += 1
                source = cmd.source[:64]  # what is remembered and shown of it
                if source in self._foreign_sources or len(self._foreign_sources) >= 256:
                    return "foreign", None
                self._foreign_sources.add(source)
                holder = (
                    "a controller token, but not the oldest"
                    if cmd.source in self.controllers
                    else "no controller token"
                )
                return "foreign", (
                    f"refused the commands of session {source or '(no source)'} "
                    f"(law {cmd.law[:40]!r}, first for state {cmd.seq}; it holds {holder}): "
                    f"the rig is bound to controller {bound or '(none: no controller token)'}"
                )
            if self.lockstep:
                ok = cmd.seq == self.published and self.latest_seq != cmd.seq
                why = f"awaiting the answer to state {self.published}"
            else:
                ok = self.latest_seq < cmd.seq <= self.published
                ok = ok and self.published - cmd.seq <= self.max_age_steps
                why = f"last published state {self.published}, last command {self.latest_seq}"
            if not ok:
                self.late += 1
                return "late", f"command answers state {cmd.seq}, {why}"
            self.latest_seq = cmd.seq
            now = time.perf_counter()
            self._round_trip(cmd.seq, now if arrived is None else arrived)
            if self._drop and self._rng.random() < self._drop:
                self.dropped += 1
            else:
                self.received += 1
                due = now + self._delay_s
                self._in_flight.append((due, PlannedForces(cmd)))
        self.arrived.set()
        return None

    def sent(self, seq: int, at: float) -> None:
        """State ``seq`` is being put now (``at``, perf_counter s)."""
        with self.lock:
            self.published = seq
            self._sent.append((seq, at))

    def take_round_trips(self) -> list[float]:
        """The round trips since the last call (at most MAX_ROUND_TRIPS, the newest)."""
        with self.lock:
            out, self.round_trips_us = self.round_trips_us[-MAX_ROUND_TRIPS:], []
        return out

    def _round_trip(self, seq: int, now: float) -> None:
        for sent_seq, at in reversed(self._sent):  # the newest first: usually the last
            if sent_seq == seq:
                self.round_trips_us.append((now - at) * 1e6)
                return

    def reject(self) -> None:
        with self.lock:
            self.rejected += 1

    def take(self, max_age_s: float) -> np.ndarray | None:
        """The force (3,) N for the period of the last published state, or None if there
        is no fresh command: the newest command delivered whose first period has come
        gives its force for this period (its own, or the one it planned if a newer
        answer is late, lost or waiting for its own period)."""
        with self.lock:
            now = time.perf_counter()
            arrived = []
            while self._in_flight and self._in_flight[0][0] <= now:
                arrived.append(self._in_flight.popleft()[1])
            if self.lockstep:
                if self.latest_seq != self.published:
                    return None  # no answer to this state: the caller timed out
                self._fifo.append(arrived[-1] if arrived else None)  # None: dropped
                delivered = self._fifo.popleft()  # the answer the link delay lets through
                arrived = [] if delivered is None else [delivered]
            elif not arrived and now - self.current_at > max_age_s:
                return None
            for planned in arrived:
                self._deliver(planned, now)
            while self._waiting and self._waiting[0].first_seq <= self.published:
                self.current = self._waiting.popleft()
            planned = self.current or (self._waiting[0] if self._waiting else None)
            return None if planned is None else planned.at(self.published)

    def _deliver(self, planned: PlannedForces, now: float) -> None:
        """A command reaches the plant's side (call under ``lock``): it waits for its first
        period; a waiting one it starts before or with gives way to it (newer news)."""
        while self._waiting and self._waiting[-1].first_seq >= planned.first_seq:
            self._waiting.pop()
        self._waiting.append(planned)
        self.current_at = now
