"""The controller node, ``antisway controller``: the anti-sway MPC on the bus.

A thin adapter around :class:`antisway.control_loop.ControlLoop`, which holds the
logic (timed targets, resume after a gap, watchdog, re-tune apply, telemetry
decimation, standby, delay compensation). It answers each ``state`` (``seq`` = k) with
one ``cmd`` carrying the same ``seq`` and its ``source`` (this session's Zenoh id).

Threads:

- **control path** — the ``state`` callback (on Zenoh's thread) stamps the arrival,
  decodes and queues the state; then, if the control path is free, it answers it right
  there: the inbox (targets, a standby's take-over, prepared re-tunes), the newest
  state, ``ctl.step``, the ``cmd`` put — first — and only then the telemetry items
  gathered (``ControlLoop.answer``) and handed to the telemetry thread. If the path is
  busy, or the state came right behind the previous answer (it waited in Zenoh's queue:
  the node is behind), the callback only wakes the **control** thread and returns, so
  the newer states come in; the newest is answered and the older ones are skipped
  (``status.skipped_states``): latency stays bounded. A hot standby instead steps every
  queued state in order (it answers nobody, so it has no deadline): its estimator and
  plan then see what the active controller's saw, and its first command after a
  take-over is the one the active controller would have sent. The control thread also
  runs the watchdog and the status ticks when states stop. The lock between the two
  (``_busy``) is the control path's own; telemetry and reload never take it. Answering
  in the callback saves the thread hand-off (measured in bench/README.md). With
  ``bus.receive: spin`` there is no callback: the control thread polls a FIFO queue of
  states without sleeping, so the path stays hot (no wake-up after idle), answers the
  newest and counts the rest as skipped; it costs a busy core.
- **telemetry** — builds and publishes ``reference``, ``plan``, ``status`` and
  ``events`` (printing events to stderr).
- **planner** — realtime: plans each new target's move (milliseconds of Python: Ruckig,
  the moving averages, the flat map's workspace check) on a clone of the reference,
  which the control thread adopts between two steps (``ControlLoop.planned``); the
  move branches off the path ahead of the last state by more than the planning takes,
  so the hand-over is exact. Lockstep plans at the state that starts the move.
- **reload** — answers ``config/reload`` queries and, with ``--watch``, polls the YAML
  file's mtime at 2 Hz; it prepares a re-tune (slow: a DARE and a QP set-up) and hands it to the
  control thread, which applies it between two steps.

The threads share the GIL: :func:`main` shortens Python's switch interval to
:data:`GIL_SWITCH_INTERVAL_S`, so a state arriving while another thread runs
Python (a re-tune's preparation is a long stretch of it) waits that long at most,
not 5 ms.

One writer per rig: the node declares the liveliness token
``antisway/<rig>/alive/controller/<zid>``. Started where another controller's token
exists, it refuses (exit 2), or with ``--standby`` it waits as a hot standby (token
``alive/standby/<zid>``): it steps every state, sends no ``cmd``, and when the active
controller's token goes away the standby with the smallest id takes over. Not when
every token went because the standby's own link did (a router restart: the active
controller is most likely still there): it takes over only if no controller token is
back :data:`REJOIN_GRACE_S` after its link is.

Reload: the file (``--config``) with the command line's ``--set`` overrides, plus
those of every accepted reload query (they stay, so a later file edit does not
silently undo them, unless that edit makes one of them a loosening: then the file
wins and the dropped overrides are reported). A query's payload, if any, is a
YAML/JSON mapping of overrides, dotted (``{"controller.limits.force_max": [30, 30,
60]}``) or nested; the reply is ``ok`` or an error reply with the reason. A query may
only tighten limits and tune weights (:func:`~antisway.control_loop.remote_reload_refusals`);
the file may change any controller setting. A change elsewhere is reported as
``restart_required``; an invalid config is rejected (``config_rejected``).

SIGINT or SIGTERM stops the node: the subscriptions and the liveliness token are
dropped, a final status is published, the session closed, exit 0.

One module of about 650 lines, on purpose: its three threads share the node's state queue,
inbox, outbox and session, and the reload thread's file and query handling ends in the
control thread's inbox; the logic they feed is :mod:`antisway.control_loop`'s.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import os
import queue
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
import zenoh

from antisway import bus
from antisway.config import Config, ConfigError, config_to_dict, load_config
from antisway.control_loop import (
    ControlLoop,
    remote_reload_refusals,
    telemetry_message,
)
from antisway.daemon import Refused, collect_due, serve
from antisway.link_delay import LinkDelay
from antisway.messages import Command, MessageError, State, Target, decode, encode
from controller.reference import KEPT_BEFORE_S, TargetError

__all__ = ["ControllerNode", "RigTaken", "main", "overrides_from_payload"]

#: How often the reload thread polls the config file with ``--watch``, s.
WATCH_PERIOD_S = 0.5

#: Python's GIL switch interval in the node, s (default 5 ms; see the module doc).
GIL_SWITCH_INTERVAL_S = 2e-4

#: An untimed move planned on the planner thread branches off the current path this
#: many times its last plan's duration after the last state (whole periods, at least
#: one): it is then adopted before it branches, so the hand-over is exact.
PLAN_LEAD_FACTOR = 1.5

#: How long a starting controller listens for another one's token, s.
PRESENCE_WAIT_S = 1.0

#: A state arriving this soon after the previous one was answered in the callback
#: had waited in Zenoh's queue: the node is behind, so it hands it to the control
#: thread instead (and so skips to the newest), s.
QUEUED_S = 50e-6

#: States the spinning control thread's queue holds (``bus.receive: spin``); it reads
#: them all each time and answers the newest.
SPIN_QUEUE = 64

#: The most states a hot standby holds to step in order (1 s at 200 Hz); beyond it
#: the oldest are skipped.
STANDBY_BACKLOG = 200

#: How long after the active controller's token went a standby looks whether its own
#: link went too (a router restart) before it takes over, s: Zenoh may deliver a closed
#: link's token deletions before it drops the link's transport, 4 ms later at most here
#: (24 deletions measured); each ms of it delays a take-over.
LINK_LOSS_CONFIRM_S = 0.01

#: A standby whose own link dropped the active controller's token takes over only if
#: that token is not back this long after its link is (the nodes' reconnection after
#: a router restart takes up to 2 s, tests/antisway/test_router_restart.py), s.
REJOIN_GRACE_S = 2.0

#: The reload thread's poll of the query channel, s.
_QUERY_POLL_S = 0.05


class RigTaken(Refused):
    """Another controller holds the rig (its liveliness token is up)."""


def overrides_from_payload(payload: bytes) -> list[str]:
    """``KEY.PATH=VALUE`` overrides from a reload query's payload (YAML/JSON mapping,
    dotted or nested keys; empty = none). Raises ConfigError naming the problem."""
    text = payload.decode("utf-8", "replace").strip()
    if not text:
        return []
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError([f"reload query: malformed YAML/JSON: {exc}"]) from None
    if not isinstance(data, dict):
        raise ConfigError([f"reload query: expected a mapping of overrides (got {text[:80]!r})"])
    out: list[str] = []

    def flatten(node: dict, prefix: str) -> None:
        for key, value in node.items():
            path = f"{prefix}{key}"
            if isinstance(value, dict) and value:
                flatten(value, path + ".")
            else:
                out.append(f"{path}={json.dumps(value)}")

    flatten(data, "")
    return out


def _changes(old: Any, new: Any, prefix: str) -> list[str]:
    """``key: old → new`` for every leaf that differs between two config dicts."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [c for k in old for c in _changes(old[k], new[k], f"{prefix}.{k}")]
    return [] if old == new else [f"{prefix}: {json.dumps(old)} → {json.dumps(new)}"]


class ControllerNode:
    """The controller node's session and threads; build it, :meth:`start`, :meth:`close`.

    Args:
        cfg: the running config.
        config_path: the YAML file it came from (None = defaults), re-read on reload.
        overrides: the command line's ``--set`` overrides.
        watch: poll ``config_path`` and reload when it changes.
        standby: wait as a hot standby if another controller holds the rig (without
            it, such a rig is refused with :class:`RigTaken`).
        delay_steps: command delay to compensate, control periods (0 = off), or
            ``"auto"``: the delay the sim reports (``link_delay_s`` in its status), in
            whole control periods.
    """

    def __init__(
        self,
        cfg: Config,
        config_path: Path | None,
        overrides: Sequence[str],
        watch: bool,
        standby: bool = False,
        delay_steps: int | str = 0,
    ) -> None:
        self.config_path = config_path
        self.overrides = list(overrides)  # the command line's, then accepted queries'
        self._cli_overrides = len(self.overrides)
        self.watch = watch and config_path is not None
        self.keys = bus.keys(cfg.bus.rig)
        # In lockstep the sim waits for each command: a re-tune for the estimated pole
        # length is then applied at the step that offers it, so runs repeat exactly.
        self._lockstep = cfg.sim.mode == "lockstep"
        self.stop = threading.Event()
        self._wake = threading.Event()
        self._busy = threading.Lock()  # the control path: Zenoh's callback or the thread
        self._inline_end = 0.0  # when the last cycle run in the callback ended
        self._next_tick = time.perf_counter()
        self._auto_steps = 0
        self._auto = delay_steps == "auto"
        settings = cfg.controller
        self._link_delay = LinkDelay(settings.dt, math.ceil(settings.delay.max_s / settings.dt))
        self._states_lock = threading.Lock()
        self._states: collections.deque[tuple[State, float]] = collections.deque()
        self._overwritten = 0  # states dropped unanswered since the last cycle
        self._inbox: collections.deque = collections.deque()
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()
        self._seqs: dict[str, int] = collections.defaultdict(int)

        self.session = bus.open_session(cfg.bus, listen=False)
        try:
            self._start(cfg, standby, delay_steps)
        except BaseException:  # a config the controller refuses: no session left open
            self.session.close()  # (its threads kept the process from exiting)
            raise

    def _start(self, cfg: Config, standby: bool, delay_steps: int | str) -> None:
        """The rest of the set-up, on the open session: presence, the control loop (its
        controller built from ``cfg``), the publishers, subscribers and threads."""
        self.zid = str(self.session.info.zid())
        self._controllers: set[str] = set()  # other controllers' tokens seen
        self._standbys: set[str] = set()
        self._presence_lock = threading.Lock()
        self._orphaned_at: float | None = None  # our link lost the active's token then
        self.sub_alive = self.session.liveliness().declare_subscriber(
            f"antisway/{cfg.bus.rig}/alive/**", self._on_token, history=True
        )
        holders = self._wait_for_presence()
        if holders and not standby:
            raise RigTaken(
                f"rig {cfg.bus.rig!r} already has a controller (session {', '.join(holders)}); "
                "stop it first, or start this one with --standby"
            )
        fixed = None if delay_steps == "auto" or not delay_steps else int(delay_steps)
        self.loop = ControlLoop(cfg, self.zid, standby=bool(holders), delay_steps=fixed)
        # Realtime: moves are planned on the planner thread (lockstep: at the state that
        # starts them, so runs repeat exactly; the sim waits anyway).
        self.loop.plan_off_path = not self._lockstep
        self._to_plan: queue.SimpleQueue = queue.SimpleQueue()
        publisher = bus.declare_publisher
        self.pub_cmd = publisher(self.session, self.keys.cmd, "cmd")
        self.pubs = {
            name: publisher(self.session, self.keys.topic(name), name)
            for name in ("reference", "estimate", "plan", "status", "events")
        }
        self.queryable = self.session.declare_queryable(self.keys.config_reload)
        self.sub_target = bus.subscribe(
            self.session, self.keys.target, Target, self._on_target, self._on_bad_target
        )
        # A standby follows the active controller's commands: the forces its estimator takes
        self.sub_cmd: zenoh.Subscriber | None = (
            bus.subscribe(self.session, self.keys.cmd, Command, self._on_cmd, lambda *_: None)
            if holders
            else None
        )
        self._spin = cfg.bus.receive == "spin"
        self.token: zenoh.LivelinessToken | None = None  # no answer before it is declared
        self.sub_state = (
            self.session.declare_subscriber(self.keys.state, zenoh.handlers.FifoChannel(SPIN_QUEUE))
            if self._spin
            else self.session.declare_subscriber(self.keys.state, self._on_state)
        )
        self.sub_status = self.session.declare_subscriber(self.keys.status, self._on_status)
        self.token = self.session.liveliness().declare_token(
            f"antisway/{cfg.bus.rig}/alive/standby/{self.zid}"
            if holders
            else self.keys.controller_token(self.zid)
        )
        self._wake.set()  # the control thread answers the states queued before the token
        self._threads = [
            threading.Thread(
                target=self._spin_loop if self._spin else self._control_loop,
                name="control",
                daemon=True,
            ),
            threading.Thread(target=self._telemetry_loop, name="telemetry", daemon=True),
            threading.Thread(target=self._reload_loop, name="reload", daemon=True),
            threading.Thread(target=self._planner_loop, name="planner", daemon=True),
        ]

    @property
    def cfg(self) -> Config:
        return self.loop.cfg

    # -- presence (Zenoh thread) --------------------------------------------------------
    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        zid = self.keys.token_zid(key)
        standby_prefix = f"antisway/{self.keys.rig}/alive/standby/"
        kind = self._standbys if key.startswith(standby_prefix) else self._controllers
        zid = key[len(standby_prefix) :] if kind is self._standbys else zid
        if not zid or zid == self.zid:
            return
        with self._presence_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                kind.add(zid)
                return
            kind.discard(zid)
            last_gone = kind is self._controllers and not self._controllers
            first = min([self.zid, *self._standbys])
        if last_gone and first == self.zid:
            # Decided a moment later: when our own link drops, Zenoh may deliver the
            # tokens' deletions before it drops the link's transport (measured).
            timer = threading.Timer(LINK_LOSS_CONFIRM_S, self._after_token_gone, (zid,))
            timer.daemon = True
            timer.start()

    def _after_token_gone(self, zid: str) -> None:
        """The active controller's token went :data:`LINK_LOSS_CONFIRM_S` ago (timer
        thread): take over, unless our own link went (then :meth:`_check_rejoin`)."""
        if self._link_down():
            with self._presence_lock:
                self._orphaned_at = time.perf_counter()
            return
        with self._presence_lock:
            if self._controllers or min([self.zid, *self._standbys]) != self.zid:
                return
        self._take_over(f"the active controller {zid}'s token went away")

    def _link_down(self) -> bool:
        """This session reaches neither a router nor a peer (every token it saw is gone)."""
        info = self.session.info
        return not list(info.routers_zid()) and not list(info.peers_zid())

    def _take_over(self, why: str) -> None:
        self._inbox.append(("take_over", why))
        self._wake.set()

    def _check_rejoin(self) -> None:
        """After our own link lost the active controller's token: take over once the link
        has been back :data:`REJOIN_GRACE_S` with no controller token (main thread)."""
        now = time.perf_counter()
        with self._presence_lock:
            if self._orphaned_at is None:
                return
            if self._controllers:  # the active one is back
                self._orphaned_at = None
                return
            first = min([self.zid, *self._standbys]) == self.zid
            if self._link_down():
                self._orphaned_at = now  # the grace counts from the link's return
                return
            if now - self._orphaned_at < REJOIN_GRACE_S:
                return
            self._orphaned_at = None
        if first:
            self._take_over(f"no controller token {REJOIN_GRACE_S:g} s after the link came back")

    def _wait_for_presence(self) -> list[str]:
        """Other controllers' ids, after listening up to :data:`PRESENCE_WAIT_S` (the
        peers link up through the sim; its token is the sign that they have)."""
        until = time.perf_counter() + PRESENCE_WAIT_S
        sim_key = self.keys.alive_sim
        seen_sim = None
        while time.perf_counter() < until:
            with self._presence_lock:
                if self._controllers:
                    return sorted(self._controllers)
            if seen_sim is None and any(
                str(r.ok.key_expr) == sim_key
                for r in self.session.liveliness().get(sim_key, timeout=0.05)
                if r.ok is not None
            ):
                seen_sim = time.perf_counter()
            if seen_sim is not None and time.perf_counter() - seen_sim > 0.2:
                break  # linked to the sim, and the gossip had time to link its peers
            time.sleep(0.02)
        with self._presence_lock:
            return sorted(self._controllers)

    # -- inputs (Zenoh threads) ---------------------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        if not self._queue_state(sample.payload.to_bytes(), now, 0) or self.token is None:
            # Before the token, an answer could reach the sim first and be refused as a
            # tokenless session's; the state waits in the queue for the control thread.
            return
        # Right behind the previous inline cycle, the sample waited in Zenoh's queue (the
        # node is behind): hand it over and return, so that the newer ones come in.
        queued = now - self._inline_end < QUEUED_S
        if not queued and self._busy.acquire(blocking=False):
            try:
                self._cycle()
            finally:
                self._busy.release()
            self._inline_end = time.perf_counter()
        else:
            self._wake.set()

    def _queue_state(self, payload: bytes, now: float, skipped: int) -> bool:
        """Decode a state into the queue (False: malformed, handed to the inbox);
        ``skipped`` older ones were dropped unread."""
        try:
            state = decode(State, payload)
        except MessageError as exc:
            self._inbox.append(("bad_state", str(exc), payload, now))
            self._wake.set()
            return False
        with self._states_lock:
            self._overwritten += skipped
            self._states.append((state, now))
            if len(self._states) > STANDBY_BACKLOG:
                self._states.popleft()
                self._overwritten += 1
        return True

    def _on_status(self, sample: zenoh.Sample) -> None:
        """A sim's status: in realtime the link's delay from its round trips
        (:mod:`antisway.link_delay`, the least delay compensated); with ``--delay-steps
        auto`` also the command delay it reports (``link_delay_s``)."""
        try:
            status = json.loads(sample.payload.to_bytes())
            if status.get("node") != "sim":
                return
            # in lockstep the sim waits for each answer: its round trips delay nothing
            realtime = status.get("mode") == "realtime"
            round_trips = (status.get("round_trips_us") or []) if realtime else []
            delay = float(status["link_delay_s"]) if self._auto else None
        except (ValueError, TypeError, KeyError, AttributeError):
            return  # not a sim status that reports its link (or malformed: the sim's)
        link = self._link_delay.update(round_trips if isinstance(round_trips, list) else [])
        if link is not None:
            self._inbox.append(("link_delay", link))
            self._wake.set()
        if delay is None or not 0 <= delay < 60:
            return
        steps = round(delay / self.cfg.controller.dt)
        if steps != self._auto_steps:
            self._auto_steps = steps
            self._inbox.append(("delay", steps, f"the sim reports sim.link.delay_s = {delay} s"))
            self._wake.set()

    def _on_cmd(self, cmd: Command) -> None:
        self._inbox.append(("applied", cmd))
        self._wake.set()

    def _on_target(self, target: Target) -> None:
        self._inbox.append(("target", target))
        self._wake.set()

    def _on_bad_target(self, reason: str, payload: bytes) -> None:
        self._inbox.append(("bad_target", reason, payload, time.perf_counter()))
        self._wake.set()

    # -- control thread -----------------------------------------------------------------
    def _control_loop(self) -> None:
        while not self.stop.is_set():
            self._wake.wait(max(0.0, self._next_tick - time.perf_counter()))
            self._wake.clear()
            with self._busy:
                self._cycle()

    def _spin_loop(self) -> None:
        """``bus.receive: spin``: poll the states' queue without sleeping, answer the
        newest (the older ones are counted as skipped), and run the inbox and the ticks
        when they are due."""
        queue_ = self.sub_state
        while not self.stop.is_set():
            try:
                sample = queue_.try_recv()
            except zenoh.ZError:
                return  # undeclared: the node is closing
            if sample is None:
                if self._inbox or time.perf_counter() >= self._next_tick:
                    with self._busy:
                        self._cycle()
                continue
            now = time.perf_counter()
            skipped = 0
            while (later := queue_.try_recv()) is not None:
                sample, skipped = later, skipped + 1
            self._queue_state(sample.payload.to_bytes(), now, skipped)
            with self._busy:
                self._cycle()

    def _cycle(self) -> None:
        """The inbox, then the newest state (a standby: every queued state, in order),
        then the loop's ticks when due; holding ``_busy`` (the control path's own lock:
        no other thread takes it)."""
        while self._inbox:
            self._handle(self._inbox.popleft())
        self._step_states(*self._take_states())
        loop, outbox = self.loop, self._outbox
        now = time.perf_counter()
        if now >= self._next_tick:
            for t in loop.tick(now):
                outbox.put(t)
            self._next_tick = loop.next_tick(now)

    def _take_states(self) -> tuple[list[tuple[State, float]], int]:
        """The queued (state, arrival) pairs, oldest first, and how many were dropped."""
        with self._states_lock:
            items = list(self._states)
            self._states.clear()
            skipped, self._overwritten = self._overwritten, 0
        return items, skipped

    def _step_states(self, items: list[tuple[State, float]], skipped: int) -> None:
        """Step the newest of ``items`` (a standby: each of them, in order), publish the
        command (first) and queue the telemetry."""
        loop, outbox = self.loop, self._outbox
        if loop.active and len(items) > 1:  # answer the newest: the older ones are stale,
            skipped += len(items) - 1
            newest, arrived = items[-1]
            # ... but a channel the newest state does not carry (a slow or late sensor's
            # sample) is a measurement the estimator would not see again: it goes along
            have = {sample.channel for sample in newest.samples}
            older = tuple(
                sample
                for state, _ in items[:-1]
                for sample in state.samples
                if sample.channel not in have
            )
            if older:
                newest = newest.model_copy(update={"samples": older + newest.samples})
            items = [(newest, arrived)]
        for state, arrived in items:
            cmd, telemetry = loop.answer(state, arrived, skipped)
            skipped = 0
            if cmd is not None:
                self.pub_cmd.put(encode(cmd))
                loop.sent((time.perf_counter() - arrived) * 1e6)
            for t in telemetry():  # after the put: none of it is in the answer's time
                outbox.put(t)
            collect_due()  # the answer is out: the collector's turn, off the state's path
            if self._lockstep:  # the sim waits: adapt at this very step, deterministically
                offer = loop.adaptation()
                if offer is not None:
                    plant, reason = offer
                    tuning = loop.ctl.prepare(loop.ctl.settings, plant)
                    for t in loop.apply(loop.cfg, tuning, reason):
                        outbox.put(t)

    def _handle(self, item: tuple) -> None:
        """One inbox item, on the control thread."""
        kind, *rest = item
        if kind == "target":
            out = self.loop.target(*rest)
            for prepared in self.loop.to_plan:
                self._to_plan.put(prepared)
            self.loop.to_plan.clear()
        elif kind == "planned":
            *planned, took_s = rest
            dt = self.cfg.controller.dt
            lead = dt * max(1, math.ceil(PLAN_LEAD_FACTOR * took_s / dt))
            self.loop.plan_lead_s = min(lead, KEPT_BEFORE_S)  # the old path is kept that far
            out = self.loop.planned(*planned)
        elif kind == "bad_target":
            out = self.loop.bad_target(*rest)
        elif kind == "bad_state":
            out = self.loop.bad_state(*rest)
        elif kind == "delay":
            out = self.loop.set_delay(*rest)
        elif kind == "link_delay":
            self.loop.set_link_delay(*rest)
            return
        elif kind == "applied":
            self.loop.applied(*rest)
            return
        elif kind == "take_over":
            if self.loop.active:
                return
            self._step_states(*self._take_states())  # catch up first, still as the standby
            self.token.undeclare()
            self.token = self.session.liveliness().declare_token(
                self.keys.controller_token(self.zid)
            )
            cmd, out = self.loop.take_over(*rest)
            if self.sub_cmd is not None:
                self.sub_cmd.undeclare()
                self.sub_cmd = None
            if cmd is not None:
                self.pub_cmd.put(encode(cmd))
        else:  # "apply"
            cfg, tuning, reason, done = rest
            out = self.loop.apply(cfg, tuning, reason)
            done.set()
        for t in out:
            self._outbox.put(t)

    # -- planner thread -----------------------------------------------------------------
    def _planner_loop(self) -> None:
        """Plan the moves the control thread prepared (each the cost of a set_target,
        milliseconds of Python) and hand them back to it, to start between two steps."""
        while not self.stop.is_set():
            try:
                target, move, timed = self._to_plan.get(timeout=0.1)
            except queue.Empty:
                continue
            start = time.perf_counter()
            try:
                move.plan()
            except Exception as exc:  # a planner's bug refuses its target, not the thread
                move.error = TargetError(f"its move could not be planned: {exc!r}")
            self._inbox.append(("planned", target, move, timed, time.perf_counter() - start))
            self._wake.set()

    # -- telemetry thread ---------------------------------------------------------------
    def _telemetry_loop(self) -> None:
        while not self.stop.is_set():
            try:
                self._publish(self._outbox.get(timeout=0.1))
            except queue.Empty:
                pass
        self._drain()

    def _drain(self) -> None:
        while True:
            try:
                self._publish(self._outbox.get_nowait())
            except queue.Empty:
                return

    def _publish(self, item: tuple) -> None:
        kind = item[0]
        topic = {"event": "events"}.get(kind, kind)
        msg = telemetry_message(item, self._seqs[topic], self.loop.last_t or 0.0, self.cfg)
        self._seqs[topic] += 1
        if kind == "event":
            print(f"antisway controller: {msg.kind}: {msg.reason}", file=sys.stderr, flush=True)
        self.pubs[topic].put(encode(msg))

    def _event(self, kind: str, reason: str, topic: str | None = None) -> None:
        self._outbox.put(("event", kind, reason, topic))

    # -- reload thread ------------------------------------------------------------------
    def _reload_loop(self) -> None:
        stamp = self._file_stamp()
        next_poll = time.perf_counter() + WATCH_PERIOD_S
        while not self.stop.is_set():
            query = self.queryable.try_recv()
            if query is not None:
                self._answer(query)
                continue
            if self.watch and time.perf_counter() >= next_poll:
                next_poll += WATCH_PERIOD_S
                now_stamp = self._file_stamp()
                if now_stamp != stamp:
                    stamp = now_stamp
                    self.reload([], f"{self.config_path} changed", remote=False)
            if not self._lockstep:
                self._adapt()
            self.stop.wait(_QUERY_POLL_S)

    def _adapt(self) -> None:
        """Realtime: build the MPC for the pole length the sway shows (plan.adapt_length)
        here, off the control path, and have it applied between two steps."""
        offer = self.loop.adaptation()
        if offer is None:
            return
        plant, reason = offer
        tuning = self.loop.ctl.prepare(self.loop.ctl.settings, plant)
        done = threading.Event()
        self._inbox.append(("apply", self.loop.cfg, tuning, reason, done))
        self._wake.set()
        done.wait(5.0)

    def _file_stamp(self) -> tuple[int, int] | None:
        try:
            st = os.stat(self.config_path) if self.config_path is not None else None
        except OSError:
            return None
        return st and (st.st_mtime_ns, st.st_size)

    def _answer(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            extra = overrides_from_payload(payload)
        except ConfigError as exc:
            self._event("config_rejected", str(exc), topic="config/reload")
            query.reply_err(str(exc))
            return
        error = self.reload(extra, "reload query", remote=True)
        if error is None:
            query.reply(self.keys.config_reload, "ok")
        else:
            query.reply_err(error)

    def reload(self, extra: list[str], why: str, remote: bool) -> str | None:
        """Reload the config with ``extra`` overrides; apply its controller section.

        A ``remote`` reload (a query) must pass :func:`remote_reload_refusals` against
        the file. Returns None when accepted, else the error (also on ``events``).
        """
        cli = self.overrides[: self._cli_overrides]
        queried = self.overrides[self._cli_overrides :]
        try:
            file = load_config(self.config_path, cli)
            new = load_config(self.config_path, [*self.overrides, *extra])
            merged = dataclasses.replace(self.cfg, controller=new.controller)  # revalidates
        except (ConfigError, ValueError) as exc:
            self._event("config_rejected", f"{why}: {exc} (the running config stays)")
            return str(exc)
        refusals = remote_reload_refusals(file, new)
        if refusals and remote:
            reason = f"{why} refused: {'; '.join(refusals)} (the running config stays)"
            self._event("config_rejected", reason, topic="config/reload")
            return reason
        if refusals:  # the file changed under earlier queries' overrides: the file wins
            self._event(
                "config_rejected",
                f"{why}: dropped the reload queries' overrides {queried}: with the new file "
                f"they would be {'; '.join(refusals)}",
            )
            del self.overrides[self._cli_overrides :]
            new = file
            merged = dataclasses.replace(self.cfg, controller=new.controller)
        else:
            self.overrides += extra
        old = self.cfg
        stale = [
            name for name in ("plant", "sim", "bus") if getattr(new, name) != getattr(old, name)
        ]
        if new.sim_dt != old.sim_dt:
            stale.append(f"the sim's step ({old.sim_dt} → {new.sim_dt} s)")
        if stale:
            self._event(
                "restart_required",
                f"{why}: changes to {', '.join(stale)} need a restart (only controller "
                "settings apply live)",
            )
        changes = _changes(
            config_to_dict(old)["controller"], config_to_dict(new)["controller"], "controller"
        )
        if changes:
            tuning = self.loop.ctl.prepare(new.controller)  # slow, off the control path
            done = threading.Event()
            self._inbox.append(("apply", merged, tuning, f"{why}: {'; '.join(changes)}", done))
            self._wake.set()
            done.wait(5.0)
        return None

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        """Start the control, telemetry and reload threads."""
        for thread in self._threads:
            thread.start()

    def run(self) -> None:
        """:meth:`start`, then wait until :attr:`stop` is set.

        Raises:
            RuntimeError: one of the node's threads ended with an exception (its
                traceback is on stderr): the node ends, its liveliness token with it, so a
                standby takes over and a supervisor sees the exit, rather than a node that
                looks alive and no longer steps, publishes or reloads.
        """
        self.start()
        while not self.stop.wait(0.2):
            self._check_rejoin()
            self._check_threads()

    def _check_threads(self) -> None:
        """Raise RuntimeError naming a thread of the node that has ended before ``stop``."""
        dead = [t.name for t in self._threads if not t.is_alive()]
        if dead and not self.stop.is_set():
            raise RuntimeError(f"the node's {', '.join(dead)} thread ended: see its traceback")

    def close(self) -> None:
        """Stop the threads, drop the liveliness token, publish a final status, close."""
        self.sub_state.undeclare()
        self.sub_target.undeclare()
        self.sub_alive.undeclare()
        if self.sub_cmd is not None:
            self.sub_cmd.undeclare()
        if self.sub_status is not None:
            self.sub_status.undeclare()
        self.stop.set()
        self._wake.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join()
        self.queryable.undeclare()
        self.token.undeclare()
        self._outbox.put(("status", self.loop.status()))
        self._drain()
        self.session.close()


def main(
    cfg: Config,
    config_path: Path | None,
    overrides: Sequence[str] = (),
    watch: bool = False,
    standby: bool = False,
    delay_steps: int | str = 0,
) -> int:
    """Run the controller node until SIGINT or SIGTERM; returns the exit code: 0 after a
    stop, 2 for a config the controller refuses or a rig another controller holds, 1 if
    the Zenoh session cannot open."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)

    def describe(node: ControllerNode) -> str:
        settings = cfg.controller
        watching = f", watching {config_path}" if node.watch else ""
        if watch and not node.watch:
            watching = ", --watch ignored (no --config file)"
        role = ", hot standby" if not node.loop.active else ""
        delay = f", delay compensation {delay_steps}" if delay_steps else ""
        return (
            f"rig {cfg.bus.rig!r}, {cfg.plant.configuration}, dt {settings.dt} s, horizon "
            f"{settings.horizon}, {cfg.bus.mode} connecting to {', '.join(cfg.bus.connect)}"
            f"{watching}{role}{delay}, session {node.zid}"
        )

    return serve(
        "controller",
        lambda: ControllerNode(cfg, config_path, overrides, watch, standby, delay_steps),
        describe,
    )
