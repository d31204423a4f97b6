"""The controller node, ``antisway controller``: the anti-sway MPC on the bus.

It answers every ``state`` (``seq`` = k) with one ``cmd`` carrying the same ``seq``,
the force and the law that produced it, and publishes its telemetry
(``reference``, ``plan``, ``status``, ``events``) without ever delaying a command.

Threads:

- **control** — the ``state`` subscriber's callback, on Zenoh's thread: decode,
  ``ctl.step``, send the ``cmd``; only then, when due, it copies the reference
  sample and the predicted states (≈ 30 µs) and queues them. Measured in lockstep
  on 2 cores against handing each state to a dedicated control thread through a
  Zenoh FIFO channel: the medians did not differ beyond the machine's noise
  (step 300–510 µs, loop 220–690 µs either way), the hand-off's tails were worse
  (worst p99 per status period 1.2–5.3 ms against 1.0–4.0 ms), so the callback it is.
- **telemetry** — builds and publishes the queued ``reference``/``plan``, every
  ``events`` message, and ``status`` at controller.telemetry.status_hz (wall
  clock); it is also the watchdog.
- **reload** — answers queries on ``config/reload`` and, with ``--watch``, polls
  the YAML file's mtime at 2 Hz; it prepares a re-tune (slow, tens of ms) and
  applies it under the controller's lock, i.e. between two steps.

The threads share the GIL: :func:`main` shortens Python's switch interval to
:data:`GIL_SWITCH_INTERVAL_S`, so a state arriving while another thread runs
Python (a re-tune is ~50 ms of it) waits that long at most, not 5 ms, the default
and a whole control period.

Rates of ``reference`` and ``plan`` are in sim time (they follow the states, so a
lockstep run that is faster than real time gets them as often per simulated
second); ``status`` is in wall time, so it keeps coming when states stop.

A ``target`` (its ``t`` is informational) replans at the current sim time, the
last state's ``t``; its optional ``velocity``/``acceleration``/``jerk`` replace
the configured reference limits for that move. A target outside the workspace,
with bad limits, or malformed is rejected on ``events`` and the running move
continues. A malformed state is counted in the status, reported on ``events``
(at most :data:`BAD_MESSAGE_EVENTS_PER_S` per second) and not answered.

Watchdog: once states have flowed, none for controller.state_timeout_s (wall
clock) sets the status fault ``"state_timeout"`` and sends one ``state_timeout``
event. The next state — or one whose ``t`` runs backwards, a restarted sim —
restarts the reference from the measured state (``ctl.reset``, no jump) and
sends ``state_resumed``.

Reload: the file (``--config``) with the command line's ``--set`` overrides, plus
those of every accepted reload query (they stay, so a later file edit does not
silently undo them). A query's payload, if any, is a YAML/JSON mapping of
overrides, dotted (``{"controller.limits.force_max": [30, 30, 60]}``) or nested;
the reply is ``ok`` or an error reply with the reason. Only the controller
section is applied live; a change elsewhere is reported as ``restart_required``.
An invalid config is rejected (``config_rejected``) and the running one stays.

SIGINT or SIGTERM stops the node: the subscriptions and the liveliness token are
dropped, a final status is published, the session closed, exit 0.
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zenoh

from antisway import bus
from antisway.config import Config, ConfigError, config_to_dict, load_config
from antisway.daemon import serve
from antisway.messages import (
    Command,
    ControllerStatus,
    Event,
    Percentiles,
    Plan,
    Reference,
    State,
    Target,
)
from controller import AntiSwayController, ReferenceLimits, StepStats, TargetError

#: At most this many bad-message events (and stderr lines) per second; the rest
#: are only counted in the status.
BAD_MESSAGE_EVENTS_PER_S = 20.0

#: How often the reload thread polls the config file with ``--watch``, s.
WATCH_PERIOD_S = 0.5

#: Python's GIL switch interval in the node, s (default 5 ms; see the module doc).
GIL_SWITCH_INTERVAL_S = 2e-4

#: The reload thread's poll of the query channel, s.
_QUERY_POLL_S = 0.05


def percentiles(values: Sequence[float]) -> Percentiles | None:
    """Median and p99 of ``values`` (µs), None for no values."""
    if not values:
        return None
    median, p99 = np.percentile(values, [50, 99])
    return Percentiles(median=float(median), p99=float(p99))


def sphere_positions(states: np.ndarray, length: float, sign: float) -> np.ndarray:
    """World positions of the sphere, (n, 3) m, for states (n, 10).

    sphere = end-effector + [x_AB, y_AB, sign·sqrt(l² − x_AB² − y_AB²)], sign = +1
    inverted, −1 hanging.
    """
    xy = states[:, 6:8]
    z = sign * np.sqrt(np.maximum(length**2 - np.sum(xy**2, axis=1), 0.0))
    return states[:, 0:3] + np.column_stack([xy, z])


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


class _RateLimit:
    """A token bucket: :meth:`allow` is true at most ``rate`` times per second."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.tokens = rate
        self.at = time.perf_counter()

    def allow(self) -> bool:
        now = time.perf_counter()
        self.tokens = min(self.rate, self.tokens + (now - self.at) * self.rate)
        self.at = now
        if self.tokens < 1:
            return False
        self.tokens -= 1
        return True


@dataclasses.dataclass
class _Counters:
    """What the control path counts; guarded by the node's lock.

    Attributes:
        solve_us, step_us: this status period's OSQP solve times and step times, µs.
    """

    steps: int = 0
    missed: int = 0
    states_rejected: int = 0
    targets_rejected: int = 0
    solve_us: list[float] = dataclasses.field(default_factory=list)
    step_us: list[float] = dataclasses.field(default_factory=list)


class ControllerNode:
    """The controller node's state and threads; build it, :meth:`start`, then :meth:`close`.

    Args:
        cfg: the running config.
        config_path: the YAML file it came from (None = defaults), re-read on reload.
        overrides: the command line's ``--set`` overrides.
        watch: poll ``config_path`` and reload when it changes.
    """

    def __init__(
        self, cfg: Config, config_path: Path | None, overrides: Sequence[str], watch: bool
    ) -> None:
        self.cfg = cfg
        self.config_path = config_path
        self.overrides = list(overrides)
        self.watch = watch and config_path is not None
        self.ctl = AntiSwayController(cfg.plant, cfg.controller)
        self.keys = bus.keys(cfg.bus.rig)
        self.stop = threading.Event()
        #: Guards ``ctl``, ``cfg``, the counters and the fields below it.
        self.lock = threading.Lock()
        self.counts = _Counters()
        self.fault: str | None = None
        self.stats: StepStats | None = None
        self.last_t: float | None = None  # the last answered state's sim time, s
        self._timed_targets: list[Target] = []  # accepted, waiting for their sim time
        self.last_state_at: float | None = None  # its arrival, perf_counter s
        self._next_reference_t = -np.inf
        self._next_plan_t = -np.inf
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()  # telemetry to publish
        self._bad_events = _RateLimit(BAD_MESSAGE_EVENTS_PER_S)
        self._event_seq = self._status_seq = self._reference_seq = self._plan_seq = 0

        self.session = bus.open_session(cfg.bus, listen=False)
        publisher = bus.declare_publisher
        self.pub_cmd = publisher(self.session, self.keys.cmd, "cmd")
        self.pub_reference = publisher(self.session, self.keys.reference, "reference")
        self.pub_plan = publisher(self.session, self.keys.plan, "plan")
        self.pub_status = publisher(self.session, self.keys.status, "status")
        self.pub_events = publisher(self.session, self.keys.events, "events")
        self.queryable = self.session.declare_queryable(self.keys.config_reload)
        self.sub_target = bus.subscribe(
            self.session, self.keys.target, Target, self._on_target, self._on_bad_target
        )
        self.sub_state = bus.subscribe(
            self.session, self.keys.state, State, self.on_state, self._on_bad_state
        )
        self.token = bus.declare_controller_token(self.session, self.keys)
        self._threads = [
            threading.Thread(target=self._telemetry_loop, name="telemetry", daemon=True),
            threading.Thread(target=self._reload_loop, name="reload", daemon=True),
        ]

    def start(self) -> None:
        """Start the telemetry and reload threads (control runs on Zenoh's callbacks)."""
        for thread in self._threads:
            thread.start()

    def run(self) -> None:
        """:meth:`start`, then wait until :attr:`stop` is set."""
        self.start()
        while not self.stop.wait(0.2):
            pass

    # -- control (Zenoh thread) ---------------------------------------------------------
    def on_state(self, state: State) -> None:
        """Answer ``state`` with a command; then queue the telemetry that is due."""
        with self.lock:
            self.last_state_at = time.perf_counter()
            resumed = self.fault is not None or (self.last_t is not None and state.t < self.last_t)
            if resumed:
                self.ctl.reset(state.t, state.x)
                if self.last_t is not None and state.t < self.last_t:
                    self._timed_targets.clear()  # they were for the old sim's clock
            while self._timed_targets and self._timed_targets[0].t <= state.t + 1e-9:
                self._start_move(self._timed_targets.pop(0), state.t)
            started = time.perf_counter()
            try:
                u = self.ctl.step(state.t, state.x)
            except ValueError as exc:
                self.counts.states_rejected += 1
                self._bad("state", f"state {state.seq} refused by the controller: {exc}")
                return
            stats = self.ctl.stats
            bus.publish(
                self.pub_cmd,
                Command(
                    seq=state.seq,
                    t=state.t,
                    u=u,
                    law=stats.law,
                    solve_time_us=stats.solve_time_us,
                    iterations=stats.iterations,
                ),
            )
            step_us = (time.perf_counter() - started) * 1e6
            settings = self.cfg.controller
            self.stats, self.last_t = stats, state.t
            counts = self.counts
            counts.steps += 1
            counts.missed += step_us > settings.dt * 1e6
            counts.solve_us.append(stats.solve_time_us)
            counts.step_us.append(step_us)
            if resumed:
                was, self.fault = self.fault, None
                self._event("state_resumed", self._resumed_reason(was, state), topic="state")
            rates = settings.telemetry
            if rates.reference_hz > 0 and state.t >= self._next_reference_t:
                self._next_reference_t = max(self._next_reference_t, state.t - settings.dt)
                self._next_reference_t += 1.0 / rates.reference_hz
                p, v, a = self.ctl.reference.at(state.t)
                self._outbox.put(("reference", state.t, p, v, a, stats.reference_done))
            if rates.plan_hz > 0 and state.t >= self._next_plan_t:
                self._next_plan_t = max(self._next_plan_t, state.t - settings.dt)
                self._next_plan_t += 1.0 / rates.plan_hz
                self._outbox.put(("plan", state.t, settings.dt, self.ctl.plan()))

    @staticmethod
    def _resumed_reason(fault: str | None, state: State) -> str:
        why = f"after {fault}" if fault else "sim time ran backwards (a restarted sim)"
        return f"states resumed {why}: reference restarted from the measured state at t = {state.t}"

    def _on_bad_state(self, reason: str, payload: bytes) -> None:
        shown = payload[:80].decode("utf-8", "replace")
        with self.lock:
            self.counts.states_rejected += 1
            self._bad("state", f"rejected state {shown!r}: {reason}")

    # -- targets (Zenoh thread) ---------------------------------------------------------
    def _on_target(self, target: Target) -> None:
        """Check a target now; start its move now, or at the first state at its ``t``."""
        with self.lock:
            try:
                self.ctl.reference.check_target(target.position)
                self._move_limits(target)
            except (TargetError, ValueError) as exc:
                self._reject_target(target, exc)
                return
            if self.last_t is not None and target.t > self.last_t:
                self._timed_targets.append(target)
                self._timed_targets.sort(key=lambda m: m.t)
                return
            self._start_move(target, self.last_t)

    def _start_move(self, target: Target, t: float | None) -> None:
        """Plan the move to ``target`` from the reference's state at ``t`` (holding the lock)."""
        try:
            duration = self.ctl.set_target(target.position, self._move_limits(target), t=t)
        except (TargetError, ValueError) as exc:
            self._reject_target(target, exc)
            return
        when = "planned at the first state" if duration is None else f"{duration:.3f} s move"
        print(
            f"antisway controller: target {list(target.position)}: {when}",
            file=sys.stderr,
            flush=True,
        )

    def _reject_target(self, target: Target, exc: Exception) -> None:
        self.counts.targets_rejected += 1
        self._event("target_rejected", f"target {target.seq}: {exc}", topic="target")

    def _move_limits(self, target: Target) -> ReferenceLimits | None:
        """The per-move reference limits a target asks for (None = the configured ones)."""
        given = {
            name: getattr(target, name)
            for name in ("velocity", "acceleration", "jerk")
            if getattr(target, name) is not None
        }
        if not given:
            return None
        try:
            return dataclasses.replace(self.cfg.controller.reference, **given)
        except ValueError as exc:
            raise TargetError(f"bad per-move limits: {exc}") from None

    def _on_bad_target(self, reason: str, payload: bytes) -> None:
        shown = payload[:80].decode("utf-8", "replace")
        with self.lock:
            self.counts.targets_rejected += 1
            self._bad("target", f"rejected target {shown!r}: {reason}")

    # -- events -------------------------------------------------------------------------
    def _bad(self, topic: str, reason: str) -> None:
        """A rate-limited ``bad_message`` event; call it holding the lock."""
        if self._bad_events.allow():
            self._event("bad_message", reason, topic=topic)

    def _event(self, kind: str, reason: str, topic: str | None = None) -> None:
        """Queue an ``events`` message (published, and printed, by the telemetry thread)."""
        self._outbox.put(("event", kind, reason, topic))

    # -- telemetry thread ---------------------------------------------------------------
    def _telemetry_loop(self) -> None:
        next_status = time.perf_counter()
        while not self.stop.is_set():
            settings = self.cfg.controller
            check = min(settings.state_timeout_s / 4, 0.05)
            now = time.perf_counter()
            wait = min(check, next_status - now) if settings.telemetry.status_hz > 0 else check
            try:
                self._publish(self._outbox.get(timeout=max(wait, 0.0)))
                while True:  # drain what is queued before the periodic work
                    self._publish(self._outbox.get_nowait())
            except queue.Empty:
                pass
            self._watchdog(settings.state_timeout_s)
            now = time.perf_counter()
            if settings.telemetry.status_hz > 0 and now >= next_status:
                self.publish_status()
                next_status = max(next_status + 1.0 / settings.telemetry.status_hz, now)
        while True:  # what the last steps queued
            try:
                self._publish(self._outbox.get_nowait())
            except queue.Empty:
                return

    def _watchdog(self, timeout_s: float) -> None:
        with self.lock:
            if self.fault is not None or self.last_state_at is None:
                return
            silent = time.perf_counter() - self.last_state_at
            if silent <= timeout_s:
                return
            self.fault = "state_timeout"
        self._publish(
            (
                "event",
                "state_timeout",
                f"no state for {silent:.3f} s (> controller.state_timeout_s = {timeout_s} s)",
                "state",
            )
        )

    def _publish(self, item: tuple) -> None:
        kind, *rest = item
        if kind == "event":
            name, reason, topic = rest
            print(f"antisway controller: {name}: {reason}", file=sys.stderr, flush=True)
            msg = Event(
                seq=self._event_seq,
                t=self.last_t or 0.0,
                source="controller",
                kind=name,
                topic=topic,
                reason=reason,
            )
            self._event_seq += 1
            bus.publish(self.pub_events, msg)
        elif kind == "reference":
            t, p, v, a, done = rest
            msg = Reference(
                seq=self._reference_seq,
                t=t,
                position=p.tolist(),
                velocity=v.tolist(),
                acceleration=a.tolist(),
                done=done,
            )
            self._reference_seq += 1
            bus.publish(self.pub_reference, msg)
        else:  # "plan"
            t, dt, states = rest
            plant = self.cfg.plant
            msg = Plan(
                seq=self._plan_seq,
                t=t,
                t0=t,
                dt=dt,
                end_effector=states[:, 0:3].tolist(),
                sphere=sphere_positions(states, plant.l, plant.sign).tolist(),
            )
            self._plan_seq += 1
            bus.publish(self.pub_plan, msg)

    def status(self) -> ControllerStatus:
        """The node's status now; starts a new period for the percentiles."""
        with self.lock:
            counts, stats = self.counts, self.stats
            solve_us, step_us = counts.solve_us, counts.step_us
            counts.solve_us, counts.step_us = [], []
            target = self.ctl.reference.target
            done = self.last_t is None or self.last_t >= self.ctl.reference.end_time()
            fields = dict(
                steps=counts.steps,
                missed_deadlines=counts.missed,
                states_rejected=counts.states_rejected,
                targets_rejected=counts.targets_rejected,
                fault=self.fault,
            )
            t = self.last_t or 0.0
        return ControllerStatus(
            seq=self._status_seq,
            t=t,
            law=stats and stats.law,
            osqp_status=stats and stats.status,
            iterations=stats and stats.iterations,
            solve_time_us=percentiles(solve_us),
            step_time_us=percentiles(step_us),
            target=target.tolist(),
            reference_done=done,
            active=stats.active if stats else (),
            slack=stats.slack if stats else 0.0,
            disturbance=stats.disturbance if stats else (0.0,) * 5,
            **fields,
        )

    def publish_status(self) -> None:
        bus.publish(self.pub_status, self.status())
        self._status_seq += 1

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
                    self.reload([], f"{self.config_path} changed")
            self.stop.wait(_QUERY_POLL_S)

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
        error = self.reload(extra, "reload query")
        if error is None:
            query.reply(self.keys.config_reload, "ok")
        else:
            query.reply_err(error)

    def reload(self, extra: list[str], why: str) -> str | None:
        """Reload the config with ``extra`` overrides; apply its controller section.

        Returns None when accepted, else the error (also sent as ``config_rejected``).
        """
        try:
            new = load_config(self.config_path, [*self.overrides, *extra])
            merged = dataclasses.replace(self.cfg, controller=new.controller)  # revalidates
        except (ConfigError, ValueError) as exc:
            self._event("config_rejected", f"{why}: {exc} (the running config stays)")
            return str(exc)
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
            tuning = self.ctl.prepare(new.controller)  # slow, off the control path
            with self.lock:  # between two steps
                self.ctl.apply(tuning)
                self.cfg = merged
            self._event("config_applied", f"{why}: {'; '.join(changes)}")
        return None

    # -- shutdown -----------------------------------------------------------------------
    def close(self) -> None:
        """Stop the threads, drop the liveliness token, publish a final status, close."""
        self.sub_state.undeclare()
        self.sub_target.undeclare()
        self.stop.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join()
        self.queryable.undeclare()
        self.token.undeclare()
        self.publish_status()
        self.session.close()


def main(
    cfg: Config, config_path: Path | None, overrides: Sequence[str] = (), watch: bool = False
) -> int:
    """Run the controller node until SIGINT or SIGTERM; returns the exit code: 0 after a
    stop, 2 for a config the controller refuses, 1 if the Zenoh session cannot open."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)

    def describe(node: ControllerNode) -> str:
        settings = cfg.controller
        watching = f", watching {config_path}" if node.watch else ""
        if watch and not node.watch:
            watching = ", --watch ignored (no --config file)"
        return (
            f"rig {cfg.bus.rig!r}, {cfg.plant.configuration}, dt {settings.dt} s, horizon "
            f"{settings.horizon}, {cfg.bus.mode} connecting to {', '.join(cfg.bus.connect)}"
            f"{watching}"
        )

    return serve("controller", lambda: ControllerNode(cfg, config_path, overrides, watch), describe)
