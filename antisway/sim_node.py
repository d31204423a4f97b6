"""The sim node, ``antisway sim``: the simulated rig on the bus.

Each step k it publishes the measured state (``seq`` = k) and then steps the plant
with a command:

- ``realtime``: steps at 1/sim_dt, paced by the wall clock on absolute deadlines
  (``time.perf_counter``; deadline k = start + k·dt, so sleeps do not add up to a
  drift), holding the latest valid command (zero-order hold). How late each step
  starts after its deadline is ``status.jitter_us``; a step more than a period late
  re-anchors the schedule (no burst to catch up) and counts in ``status.overruns``
  (the schedule time so given up: ``status.overrun_s``).
- ``lockstep``: after publishing state k it waits for the command answering it
  (``seq`` = k), then steps at once: deterministic, and as fast as the loop allows.
  It publishes state 0 only once a controller is there (its liveliness token
  ``alive/controller/<zid>`` is up and a subscriber matches ``state``), so a run does
  not depend on which process started first.

One writer per rig: the sim binds to the controller whose token
``alive/controller/<zid>`` appeared first among the live ones (``status.controller``,
a ``controller_bound`` event at each change), and applies only the commands whose
``source`` is that zid. Every other command is *foreign*: counted
(``status.commands_foreign``), never applied, and each foreign source is reported
once on ``events`` (``foreign_command``). When the bound token goes, the next oldest
live one takes the rig. ``sim.link`` drops (seeded) and delays the accepted commands
on purpose (``status.commands_dropped``).

A command answers state ``seq``; it is *late* (counted, reported on ``events``, not
applied) when it answers a state other than the one awaited in lockstep, or, in
realtime, one older than the last applied command, newer than the last published
state, or older than ``sim.command_timeout_s``. A malformed command (not JSON,
wrong types or lengths, NaN, inf) is *rejected* the same way. Neither reaches the
plant; a huge finite force does, and the actuator saturates it.

Without a fresh command for ``sim.command_timeout_s`` (in realtime also before the
first one) the node steps the plant under the rig's own safe action
(``Simulator.step_safe``: the inverted pole held upright by the drive's LQR about where
the end-effector was when the commands stopped, the hanging load braked; see
sim/safe_action.py): ``status.safe_action`` is true, and one ``command_timeout`` event
marks each episode after commands had started. The first valid command after it
replaces the safe action at the next step. A simulator fault is reported once on
``events``; the frozen state (with ``fault`` set) and the status keep coming. SIGINT or
SIGTERM stops the node: its liveliness token is dropped, a final status published, the
session closed, exit 0.

The decisions about each command (binding, lateness, the link's drops and delay) are
the inbox's (:class:`antisway.sim_inbox.CommandInbox`); this module holds the loop,
the pacing and the publishing.
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import zenoh

from antisway import bus
from antisway.config import Config
from antisway.daemon import serve
from antisway.messages import (
    Command,
    Event,
    EventKind,
    FaultInfo,
    Percentiles,
    SimStatus,
    State,
    Truth,
    encode,
    sample_message,
)
from antisway.rate_limit import RateLimit
from antisway.sim_inbox import CommandInbox
from sim import Simulator

#: At most this many bad-command events (and stderr lines) per second; the rest are
#: only counted in the status, so a flood of garbage cannot flood the bus.
BAD_COMMAND_EVENTS_PER_S = 20.0

#: Longest single wait in lockstep, s, so a stop request or a status is never held up.
_WAIT_SLICE_S = 0.02


class SimNode:
    """The sim node's state and loop; build it, then :meth:`run` until ``stop`` is set."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.settings = cfg.sim
        self.dt = cfg.sim_dt
        self.lockstep = cfg.sim.mode == "lockstep"
        rig_sim = cfg.rig_sim
        self.sim = Simulator(cfg.truth, rig_sim, self.dt, cfg.sim_sensors)
        self._drives = rig_sim.actuator.mode  # what a command must carry
        self.keys = bus.keys(cfg.bus.rig)
        self.stop = threading.Event()
        self.inbox = CommandInbox(
            self.lockstep,
            max(1, round(cfg.sim.command_timeout_s / self.dt)),
            cfg.sim.link,
            self.dt,
            cfg.sim.seed,
        )
        self.safe_action = True
        self._commands_started = False
        self._fault_reported = False
        self._event_seq = 0
        self._status_seq = 0
        self._bad_events = RateLimit(BAD_COMMAND_EVENTS_PER_S)
        self._events_lock = threading.Lock()
        self._rate_k, self._rate_at = 0, time.perf_counter()
        self._rate_hz = 0.0
        self._late_us: list[float] = []  # realtime: each step's start after its deadline, µs
        self._overruns = 0
        self._overrun_s = 0.0  # schedule time given up by the re-anchors, s

        self.session = bus.open_session(cfg.bus, listen=True)
        self.pub_state = bus.declare_publisher(self.session, self.keys.state, "state")
        self.pub_truth = bus.declare_publisher(self.session, self.keys.truth, "truth")
        self.pub_status = bus.declare_publisher(self.session, self.keys.status, "status")
        self.pub_events = bus.declare_publisher(self.session, self.keys.events, "events")
        self.token = self.session.liveliness().declare_token(self.keys.alive_sim)
        self.controller_alive = threading.Event()
        self.sub_alive = self.session.liveliness().declare_subscriber(
            self.keys.alive_controller, self._on_controller_token, history=True
        )
        self.sub_cmd = bus.subscribe(
            self.session,
            self.keys.cmd,
            Command,
            self._on_command,
            self._on_bad_command,
            arrival=True,
        )

    # -- commands (Zenoh thread) ------------------------------------------------------
    def _on_controller_token(self, sample: zenoh.Sample) -> None:
        zid = self.keys.token_zid(str(sample.key_expr))
        before, after = self.inbox.token(zid, sample.kind == zenoh.SampleKind.PUT)
        if after is None:
            self.controller_alive.clear()
        else:
            self.controller_alive.set()
        if after != before:
            self._event(
                "controller_bound",
                f"the rig is bound to controller {after}"
                if after
                else f"controller {before} is gone: no controller holds the rig",
                topic="cmd",
            )

    def _on_command(self, cmd: Command, arrived: float) -> None:
        drives = self._drives
        if cmd.mode != drives and cmd.source == self.inbox.bound:  # others: foreign below
            self.inbox.reject()
            units = {"force": "forces, N", "speed": "speed setpoints, m/s"}
            self._bad_command_event(
                f"rejected command for state {cmd.seq}: it carries {units[cmd.mode]} "
                f"(mode {cmd.mode!r}), but the rig's drives take {units[drives]} "
                f"(sim.actuator.mode: {drives})"
            )
            return
        verdict = self.inbox.offer(cmd, arrived)
        if verdict is None:
            return
        kind, reason = verdict
        if kind == "foreign":
            if reason is not None:
                self._event("foreign_command", reason, topic="cmd")
        elif reason is not None:
            self._bad_command_event(f"late command: {reason}")

    def _on_bad_command(self, reason: str, payload: bytes) -> None:
        self.inbox.reject()
        shown = payload[:80].decode("utf-8", "replace")
        self._bad_command_event(f"rejected command {shown!r}: {reason}")

    def _bad_command_event(self, reason: str) -> None:
        with self._events_lock:
            if not self._bad_events.allow(time.perf_counter()):
                return
        self._event("bad_message", reason, topic="cmd")

    # -- publishing -------------------------------------------------------------------
    def _event(self, kind: EventKind, reason: str, topic: str | None = None) -> None:
        print(f"antisway sim: {kind}: {reason}", file=sys.stderr, flush=True)
        with self._events_lock:
            seq = self._event_seq
            self._event_seq += 1
        msg = Event(seq=seq, t=self.sim.t, source="sim", kind=kind, topic=topic, reason=reason)
        bus.publish(self.pub_events, msg)

    def _publish_state(self) -> None:
        """The sensors' samples on ``state`` (what the controller answers), then the truth
        on ``truth`` (for metrics and tools), both numbered by the step."""
        sim = self.sim
        kind = sim.fault and sim.fault.kind
        samples = [sample_message(s) for s in sim.measure()]
        payload = encode(State(seq=sim.k, t=sim.t, samples=samples, fault=kind))
        self.inbox.sent(sim.k, time.perf_counter())  # a late answer is now refused,
        self.inbox.arrived.clear()  # so no older one can set this after the clear
        self.pub_state.put(payload)
        self.pub_truth.put(encode(Truth(seq=sim.k, t=sim.t, x=sim.state.tolist(), fault=kind)))

    def status(self) -> SimStatus:
        """The node's status now (the round trips since the last status move into it)."""
        fault = self.sim.fault
        inbox, link = self.inbox, self.settings.link
        with inbox.lock:
            counts = inbox.received, inbox.rejected, inbox.late, inbox.foreign, inbox.dropped
            bound = inbox.bound
        return SimStatus(
            seq=self._status_seq,
            t=self.sim.t,
            mode=self.settings.mode,
            rate_hz=self._rate_hz,
            commands_received=counts[0],
            commands_rejected=counts[1],
            commands_late=counts[2],
            fault=fault and FaultInfo(kind=fault.kind, reason=fault.reason, t=fault.t),
            safe_action=self.safe_action,
            controller=bound,
            commands_foreign=counts[3],
            commands_dropped=counts[4],
            link_drop=link.drop,
            link_delay_s=link.delay_s,
            jitter_us=Percentiles.of(self._late_us),
            round_trips_us=self.inbox.take_round_trips(),
            overruns=self._overruns,
            overrun_s=self._overrun_s,
        )

    def _publish_status(self) -> None:
        now = time.perf_counter()
        if now > self._rate_at:
            self._rate_hz = (self.sim.k - self._rate_k) / (now - self._rate_at)
        self._rate_k, self._rate_at = self.sim.k, now
        bus.publish(self.pub_status, self.status())
        self._late_us = []
        self._status_seq += 1

    # -- the loop ---------------------------------------------------------------------
    def _step(self, u: np.ndarray | None) -> None:
        """Step the plant with ``u`` (3,) N, or under the safe action if None."""
        if u is None:
            if not self.safe_action and self._commands_started:
                self._event(
                    "command_timeout",
                    f"no valid command for {self.settings.command_timeout_s} s: "
                    "applying the safe action",
                    topic="cmd",
                )
            self.safe_action = True
            self.sim.step_safe()
        else:
            self._commands_started = True
            self.safe_action = False
            self.sim.step(u)
        if self.sim.fault is not None and not self._fault_reported:
            self._fault_reported = True
            self._event("fault", f"{self.sim.fault.kind}: {self.sim.fault.reason}")

    def _await_answer(self, next_status: float) -> float:
        """Lockstep: wait for the answer to the published state or the timeout; keeps
        the status going. Returns the next status time."""
        give_up = time.perf_counter() + self.settings.command_timeout_s
        while not self.stop.is_set():
            now = time.perf_counter()
            if now >= next_status:
                self._publish_status()
                next_status = max(next_status + 1.0 / self.settings.status_hz, now)
            if now >= give_up or self.inbox.arrived.wait(
                min(_WAIT_SLICE_S, give_up - now, max(next_status - now, 0.0))
            ):
                break
        return next_status

    def _await_controller(self) -> float:
        """Lockstep: wait until a controller is there (see module doc), keeping the
        status going. Returns the next status time."""
        next_status = time.perf_counter()
        while not self.stop.is_set():
            if self.controller_alive.is_set() and self.pub_state.matching_status.matching:
                break
            now = time.perf_counter()
            if now >= next_status:
                self._publish_status()
                next_status = now + 1.0 / self.settings.status_hz
            self.stop.wait(_WAIT_SLICE_S)
        return next_status

    def run(self) -> None:
        """Step until ``stop`` is set."""
        status_period = 1.0 / self.settings.status_hz
        next_status = self._await_controller() if self.lockstep else time.perf_counter()
        deadline = time.perf_counter()
        while not self.stop.is_set():
            self._publish_state()
            if self.lockstep:
                next_status = self._await_answer(next_status)
                if self.stop.is_set():
                    break
            else:
                deadline += self.dt
                now = time.perf_counter()
                if deadline > now:
                    time.sleep(deadline - now)
                    now = time.perf_counter()
                self._late_us.append((now - deadline) * 1e6)
                if now - deadline > self.dt:  # overrun: re-anchor, do not burst
                    self._overruns += 1
                    self._overrun_s += now - deadline
                    deadline = now
                if now >= next_status:
                    self._publish_status()
                    next_status = max(next_status + status_period, now)
            self._step(self.inbox.take(self.settings.command_timeout_s))

    def close(self) -> None:
        """Drop the liveliness token, publish a final status, close the session."""
        self.sub_cmd.undeclare()
        self.sub_alive.undeclare()
        self.token.undeclare()
        self._publish_status()
        self.session.close()


def main(cfg: Config) -> int:
    """Run the sim node until SIGINT or SIGTERM; returns the exit code: 0 after a stop,
    2 for a config the simulator refuses, 1 if the Zenoh session cannot open."""

    def describe(node: SimNode) -> str:
        return (
            f"rig {cfg.bus.rig!r}, mode {cfg.sim.mode}, {1.0 / node.dt:.1f} Hz "
            f"(dt {node.dt} s, {node.sim.integrator} step), "
            f"listening on {', '.join(cfg.bus.listen)}"
        )

    return serve("sim", lambda: SimNode(cfg), describe)
