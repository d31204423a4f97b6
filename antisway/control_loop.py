"""The controller node's logic, without Zenoh, threads or a clock of its own.

:class:`ControlLoop` is fed with decoded messages and the times they arrived (any
monotonic clock, s) and returns what to publish: the ``cmd`` answering a state, and
the telemetry that is due (events, reference samples, plans, statuses) as plain
:data:`Telemetry` items, which :func:`telemetry_message` turns into messages off the
control path (:meth:`ControlLoop.answer` defers the telemetry's work until after the
command's put). It holds the timed targets, the resume after a gap, the watchdog, the
apply of a prepared re-tune, the telemetry decimation, the hot-standby role and the
delay compensation. :mod:`antisway.controller_node` is the adapter that feeds it.

:func:`remote_reload_refusals` is the policy for re-tunes asked for over the bus: they
may tighten the limits the config file sets and tune weights, never loosen a limit
beyond the file's value.

One module of about 500 lines, on purpose: the loop's decisions (a timed target, a
resume, a fault, a re-tune, a take-over, the delay) all act on the same controller and
counters between two states, and this is the one place that orders them; split by
topic, each part would reach into the others' state. The reload policy is small and
stands apart at the top.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Callable
from typing import Any

import numpy as np

from antisway.config import Config
from antisway.messages import (
    Command,
    ControllerStatus,
    Estimate,
    Event,
    Percentiles,
    Plan,
    ReferenceSample,
    State,
    Target,
)
from antisway.rate_limit import RateLimit
from antisway.rig import rig_of
from controller import AntiSwayController, ReferenceLimits, StepStats, TargetError
from controller.mpc import Tuning
from controller.planning import PreparedMove
from controller.plant_models import HoistModel
from model import PlantParams

#: A telemetry item: ``("event", kind, reason, topic)``, ``("reference", t, p, v, a,
#: done)``, ``("estimate", t, acts_at, x (10,), disturbance (5,), (length, std) or
#: None)``, ``("plan", t, dt, the function giving the states (N+1, 10))`` (the
#: prediction runs off the control path) or ``("status", ControllerStatus)``.
Telemetry = tuple

#: At most this many bad-message events per second; the rest are only counted.
BAD_MESSAGE_EVENTS_PER_S = 20.0

#: Sim time slack when comparing a timed target's ``t`` with a state's, s.
_T_EPS = 1e-9


# -- the remote reload policy ---------------------------------------------------------
#: Controller sections a remote reload may change freely.
REMOTE_FREE = ("weights", "telemetry")
#: Per limit: +1 = a tighter value is smaller (a maximum), −1 = larger (a minimum).
REMOTE_TIGHTEN = {
    "limits.force_min": -1,
    "limits.force_max": +1,
    "limits.sway_deg": +1,
    "limits.workspace_min": -1,
    "limits.workspace_max": +1,
    "limits.velocity_max": +1,
    "reference.velocity": +1,
    "reference.acceleration": +1,
    "reference.jerk": +1,
}


def _leaves(node: Any, prefix: str) -> dict[str, Any]:
    if dataclasses.is_dataclass(node):
        out: dict[str, Any] = {}
        for f in dataclasses.fields(node):
            out |= _leaves(getattr(node, f.name), f"{prefix}{f.name}.")
        return out
    return {prefix[:-1]: node}


def _show(value: Any) -> str:
    return json.dumps(list(value) if isinstance(value, tuple) else value)


def remote_reload_refusals(file: Config, new: Config) -> list[str]:
    """Why a remote reload (a ``config/reload`` query) may not turn ``file`` into ``new``.

    ``file`` is the config file with the command line's overrides, ``new`` the config
    the query asks for. Allowed: any change of ``controller.weights`` and
    ``controller.telemetry``; a limit of :data:`REMOTE_TIGHTEN` at or inside the
    file's value (per axis). Everything else must stay the file's; only the file
    (``--watch``) can change it. Returns one reason per refused key (empty = allowed).
    """
    old, want = _leaves(file.controller, ""), _leaves(new.controller, "")
    refusals = []
    for key, value in want.items():
        was = old[key]
        if value == was or key.split(".")[0] in REMOTE_FREE:
            continue
        direction = REMOTE_TIGHTEN.get(key)
        if direction is None:
            refusals.append(
                f"controller.{key}: {was} → {value}: only the config file (--watch) may change it"
            )
            continue
        loose = np.any(direction * (np.asarray(value, float) - np.asarray(was, float)) > 0)
        if loose:
            refusals.append(
                f"controller.{key}: {_show(value)} is looser than the config file's "
                f"{_show(was)}: a remote reload may only tighten it"
            )
    for name in ("plant", "sim", "bus"):
        if getattr(new, name) != getattr(file, name):
            refusals.append(f"{name}: a remote reload may change only controller settings")
    return refusals


# -- the loop -------------------------------------------------------------------------
@dataclasses.dataclass
class _Counters:
    """What the control path counts.

    Attributes:
        solve_us, step_us: this status period's OSQP solve times and step times, µs.
    """

    steps: int = 0
    missed: int = 0
    skipped: int = 0
    states_rejected: int = 0
    targets_rejected: int = 0
    solve_us: list[float] = dataclasses.field(default_factory=list)
    step_us: list[float] = dataclasses.field(default_factory=list)


class ControlLoop:
    """The controller node's logic; call it from one thread only.

    Args:
        cfg: the running config.
        source: the sending controller's identity, carried by every ``cmd``.
        standby: start as a hot standby: step every state (estimator and reference
            stay current) but return no command until :meth:`take_over`.
        delay_steps: the link's delay known beforehand, control periods (a command
            takes that long to reach the rig: compensated at least, and the period the
            rig applies it from, ``Command.delay_steps``); the controller measures the
            whole delay itself too, the drives' own dead time with it.

    Each ``now`` is the arrival time of what is handed in, on the adapter's monotonic
    clock, s. Rates of ``reference`` and ``plan`` are in sim time; the status and the
    watchdog in ``now`` time, so they keep going when states stop.
    """

    def __init__(
        self, cfg: Config, source: str = "", standby: bool = False, delay_steps: int | None = None
    ) -> None:
        if delay_steps is not None and delay_steps < 0:
            raise ValueError(f"delay_steps must be >= 0 (got {delay_steps})")
        self.cfg = cfg
        self.source = source
        self.active = not standby
        self.ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors, adapt_in_step=False)
        #: Targets arrive, and the reference and status leave, in the rig's target frame.
        self.rig = rig_of(cfg.plant)
        self.ctl.forces_act = self.active
        # the link's delay, control periods: told (delay_steps, the sim's link_delay_s)
        # and measured from the round trips (set_link_delay); the larger is the floor
        self._link_told = 0 if delay_steps is None else delay_steps
        self._link_measured = 0
        self._set_link_floor()
        self.counts = _Counters()
        self.fault: str | None = None
        self.last_t: float | None = None  # the last answered state's sim time, s
        self.last_state_at: float | None = None  # its arrival (now), s
        self._timed: list[Target] = []  # accepted, waiting for their sim time
        #: Plan moves off the control path (the node's planner thread): a target then
        #: goes to :attr:`to_plan` and starts when :meth:`planned` hands it back.
        self.plan_off_path = False
        #: How far ahead of the last state an untimed move prepared off the path branches
        #: off the current path, s (the node keeps it above its planning time, so the
        #: move is adopted before then and the hand-over is exact).
        self.plan_lead_s = cfg.controller.dt
        #: Moves prepared for the planner: (target, move, timed), oldest first.
        self.to_plan: list[tuple[Target, PreparedMove, bool]] = []
        self._planned: dict[int, PreparedMove] = {}  # timed targets' moves (by id)
        self._next_reference_t = -np.inf
        self._next_plan_t = -np.inf
        self._next_status_at: float | None = None
        self._bad_events = RateLimit(BAD_MESSAGE_EVENTS_PER_S)
        self._shadow: Command | None = None  # a standby's answer to the last state
        self._applied: dict[int, tuple[float, ...]] = {}  # a standby's: the active's forces

    # -- states -----------------------------------------------------------------------
    @property
    def stats(self) -> StepStats | None:
        """What the step of the last answered state did (None before one): the
        controller's, made when read (off the state's path: its telemetry and status)."""
        return None if self.last_t is None else self.ctl.stats

    def _ahead(self) -> list[list[float]]:
        """The forces the last step planned ahead of its own, for its command."""
        m = self.cfg.controller.ahead_steps
        return self.ctl.forces_ahead(m).tolist() if m else []

    def state(
        self, state: State, now: float, skipped: int = 0
    ) -> tuple[Command | None, list[Telemetry]]:
        """Answer ``state`` (arrived at ``now``; ``skipped`` older states were dropped
        unanswered to get to it). Returns the command (None in standby, or if the
        controller refuses the state) and the telemetry due."""
        cmd, telemetry = self.answer(state, now, skipped)
        return cmd, telemetry()

    def answer(
        self, state: State, now: float, skipped: int = 0
    ) -> tuple[Command | None, Callable[[], list[Telemetry]]]:
        """:meth:`state` with its telemetry deferred, so that the command goes out first:
        returns the command and the function that returns the telemetry due (the
        reference sample, the estimate and the plan's inputs are read from the
        controller then). Call that function after the command's put and before the
        next state."""
        out: list[Telemetry] = []
        self.counts.skipped += skipped
        backwards = self.last_t is not None and state.t < self.last_t
        self.last_state_at = now
        resumed = self.fault is not None or backwards
        if resumed:
            goal = self.ctl.reference.target
            try:
                self.ctl.reset(state.t, state.measurement())
            except ValueError as exc:  # e.g. a stop Ruckig cannot plan from an absurd state
                self.counts.states_rejected += 1
                self._bad_message_event(
                    "state", f"state {state.seq}: cannot restart from it: {exc}", now, out
                )
                return None, lambda: out
            if backwards:
                self._timed.clear()  # they were for the old sim's clock
                self._planned.clear()
            elif np.linalg.norm(goal - self.ctl.reference.target) > 1e-9:
                # the move the gap interrupted goes on, from where the rig is now
                try:
                    self.ctl.set_target(goal, t=state.t)
                except TargetError as exc:
                    out.append(("event", "target_rejected", f"after the gap: {exc}", "target"))
        t = state.t + self.ctl.delay_steps * self.cfg.controller.dt  # when the force acts
        while self._timed and self._timed[0].t <= state.t + _T_EPS:
            target = self._timed.pop(0)
            move = self._planned.pop(id(target), None)
            if move is not None:
                self._start_prepared(target, move, out)
            else:
                self._start_move(target, t, out)  # on the controller's clock
        try:
            u = self.ctl.step(state.t, state.measurement())
        except ValueError as exc:
            self.counts.states_rejected += 1
            self._bad_message_event(
                "state", f"state {state.seq} refused by the controller: {exc}", now, out
            )
            return None, lambda: out
        law, iterations, solve_time_us = self.ctl.last_solve()  # (its stats: made when read)
        cmd = Command(
            seq=state.seq,
            t=state.t,
            u=u.tolist(),  # the force as floats: pydantic checks them faster than an array
            law=law,
            mode=self.ctl.settings.drive.mode,
            solve_time_us=solve_time_us,
            iterations=iterations,
            source=self.source,
            # the rig applies it from state seq + the link's delay: the drives' own dead
            # time, the rest of the delay compensated, follows on the rig
            delay_steps=self.ctl.link_delay_steps,
            ahead=self._ahead(),
        )
        if not self.active:  # kept: the answer a take-over sends at once
            self._shadow, cmd = cmd, None
            applied = self._applied.pop(state.seq, None)
            if applied is not None:
                self.ctl.force_applied(applied)
        self.last_t = state.t
        self.counts.steps += 1
        self.counts.solve_us.append(solve_time_us)
        if resumed:
            was, self.fault = self.fault, None
            why = f"after {was}" if was else "sim time ran backwards (a restarted sim)"
            out.append(
                (
                    "event",
                    "state_resumed",
                    f"states resumed {why}: reference restarted from the measured state at "
                    f"t = {state.t}, towards the same target",
                    "state",
                )
            )
        return cmd, functools.partial(self._due, state.t, t, out)

    def _due(self, t: float, acts_at: float, out: list[Telemetry]) -> list[Telemetry]:
        """``out`` and the decimated telemetry due after the step at sim time ``t`` s
        whose force acts at ``acts_at`` s: the reference sample and the estimate, the
        plan's inputs."""
        settings = self.cfg.controller
        rates = settings.telemetry
        if rates.reference_hz > 0 and t >= self._next_reference_t:
            self._next_reference_t = max(self._next_reference_t, t - settings.dt)
            self._next_reference_t += 1.0 / rates.reference_hz
            sample = self.ctl.reference.sample(t, settings.dt, 0)  # on the grid: a slice
            p, v, a = sample.position[0], sample.velocity[0], sample.acceleration[0]
            p = self.rig.from_controller(p)
            out.append(("reference", t, p, v.copy(), a.copy(), self.stats.reference_done))
            length = self.ctl.length_estimate()
            out.append(("estimate", t, acts_at, self.ctl.estimate, self.stats.disturbance, length))
        if rates.plan_hz > 0 and t >= self._next_plan_t:
            self._next_plan_t = max(self._next_plan_t, t - settings.dt)
            self._next_plan_t += 1.0 / rates.plan_hz
            out.append(("plan", t, settings.dt, self.ctl.plan_later()))
        return out

    def sent(self, step_us: float) -> None:
        """Record the time from a state's arrival to its command's put, µs."""
        self.counts.step_us.append(step_us)
        self.counts.missed += step_us > self.cfg.controller.dt * 1e6

    def bad_state(self, reason: str, payload: bytes, now: float) -> list[Telemetry]:
        """A payload on ``state`` that is not a state: counted, reported (rate-limited)."""
        self.counts.states_rejected += 1
        return self._malformed("state", reason, payload, now)

    # -- targets ----------------------------------------------------------------------
    def target(self, target: Target) -> list[Telemetry]:
        """Check a target; start its move now, or at the first state at its ``t`` (before
        the first state, at the first state at its ``t``)."""
        out: list[Telemetry] = []
        try:
            self.ctl.reference.check_target(self.rig.to_controller(target.position))
            self._move_limits(target)
        except (TargetError, ValueError) as exc:
            self._reject_target(target, exc, out)
            return out
        timed = self.last_t is None or target.t > self.last_t
        if timed:
            self._timed.append(target)
            self._timed.sort(key=lambda m: m.t)
        if self.plan_off_path and self.last_t is not None:
            # when it branches, on the controller's clock (when the forces act)
            start = target.t if timed else self.last_t + self.plan_lead_s
            at = start + self.ctl.delay_steps * self.cfg.controller.dt
            position = self.rig.to_controller(target.position)
            move = self.ctl.prepare_target(position, self._move_limits(target), t=at)
            self.to_plan.append((target, move, timed))
        elif not timed:
            self._start_move(target, self.last_t, out)
        return out

    def planned(self, target: Target, move: PreparedMove, timed: bool) -> list[Telemetry]:
        """A move from :attr:`to_plan`, planned: an untimed one starts now; a timed one
        at its time, if it is still waiting for it (else it has started without it)."""
        out: list[Telemetry] = []
        if not timed:
            self._start_prepared(target, move, out)
        elif any(waiting is target for waiting in self._timed):
            self._planned[id(target)] = move
        return out

    def bad_target(self, reason: str, payload: bytes, now: float) -> list[Telemetry]:
        """A payload on ``target`` that is not a target: counted, reported (rate-limited)."""
        self.counts.targets_rejected += 1
        return self._malformed("target", reason, payload, now)

    def _malformed(self, topic: str, reason: str, payload: bytes, now: float) -> list[Telemetry]:
        out: list[Telemetry] = []
        shown = payload[:80].decode("utf-8", "replace")
        self._bad_message_event(topic, f"rejected {topic} {shown!r}: {reason}", now, out)
        return out

    def _start_move(self, target: Target, t: float | None, out: list[Telemetry]) -> None:
        try:
            position = self.rig.to_controller(target.position)
            self.ctl.set_target(position, self._move_limits(target), t=t)
        except (TargetError, ValueError) as exc:
            self._reject_target(target, exc, out)

    def _start_prepared(self, target: Target, move: PreparedMove, out: list[Telemetry]) -> None:
        try:
            self.ctl.set_prepared_target(move)
        except (TargetError, ValueError) as exc:
            self._reject_target(target, exc, out)

    def _reject_target(self, target: Target, exc: Exception, out: list[Telemetry]) -> None:
        self.counts.targets_rejected += 1
        where = self.rig.in_controller_words(target.position)
        out.append(("event", "target_rejected", f"target {target.seq}{where}: {exc}", "target"))

    def _move_limits(self, target: Target) -> ReferenceLimits | None:
        """The per-move reference limits a target asks for (None = the configured ones)."""
        try:
            return target.limits(self.cfg.controller.reference)
        except ValueError as exc:
            raise TargetError(f"bad per-move limits: {exc}") from None

    def _bad_message_event(self, topic: str, reason: str, now: float, out: list[Telemetry]) -> None:
        if self._bad_events.allow(now):
            out.append(("event", "bad_message", reason, topic))

    # -- time -------------------------------------------------------------------------
    def tick(self, now: float) -> list[Telemetry]:
        """The watchdog and the periodic status at ``now``; call it at :meth:`next_tick`."""
        out: list[Telemetry] = []
        settings = self.cfg.controller
        timeout = settings.state_timeout_s
        if self.fault is None and self.last_state_at is not None:
            silent = now - self.last_state_at
            if silent > timeout:
                self.fault = "state_timeout"
                reason = f"no state for {silent:.3f} s (> controller.state_timeout_s = {timeout} s)"
                out.append(("event", "state_timeout", reason, "state"))
        hz = settings.telemetry.status_hz
        if hz > 0:
            if self._next_status_at is None:
                self._next_status_at = now
            if now >= self._next_status_at:
                out.append(("status", self.status()))
                self._next_status_at = max(self._next_status_at + 1.0 / hz, now)
        return out

    def next_tick(self, now: float) -> float:
        """When :meth:`tick` has something to do next (at the latest), on ``now``'s clock."""
        settings = self.cfg.controller
        at = now + min(settings.state_timeout_s / 4, 0.05)
        if self.fault is None and self.last_state_at is not None:
            at = min(at, self.last_state_at + settings.state_timeout_s + 1e-6)
        if settings.telemetry.status_hz > 0 and self._next_status_at is not None:
            at = min(at, self._next_status_at)
        return at

    def status(self) -> ControllerStatus:
        """The status now; starts a new period for the percentiles."""
        counts, stats = self.counts, self.stats
        solve_us, step_us = counts.solve_us, counts.step_us
        counts.solve_us, counts.step_us = [], []
        done = self.last_t is None or self.last_t >= self.ctl.reference.end_time()
        return ControllerStatus(
            seq=0,  # the adapter numbers the statuses it publishes
            t=self.last_t or 0.0,
            law=stats and stats.law,
            osqp_status=stats and stats.status,
            iterations=stats and stats.iterations,
            solve_time_us=Percentiles.of(solve_us),
            step_time_us=Percentiles.of(step_us),
            steps=counts.steps,
            missed_deadlines=counts.missed,
            skipped_states=counts.skipped,
            states_rejected=counts.states_rejected,
            targets_rejected=counts.targets_rejected,
            fault=self.fault,
            # before the first state the rig rests where the target frame starts
            target=[0.0, 0.0, 0.0]
            if self.last_t is None
            else self.rig.from_controller(self.ctl.reference.target).tolist(),
            reference_done=done,
            active=stats.active if stats else (),
            slack=stats.slack if stats else 0.0,
            disturbance=stats.disturbance if stats else (0.0,) * 5,
            standby=not self.active,
            delay_steps=self.ctl.delay_steps,
        )

    # -- roles and re-tunes -------------------------------------------------------------
    def applied(self, cmd: Command) -> None:
        """A standby hears the active controller's command: the force the rig holds, which
        its estimator takes in place of its own shadow force (else it books the difference
        as a disturbance, and its first command after a take-over jumps)."""
        if self.active or cmd.source == self.source:
            return
        if self._shadow is not None and cmd.seq == self._shadow.seq:
            self.ctl.force_applied(cmd.u)
        elif self.last_t is None or self._shadow is None or cmd.seq > self._shadow.seq:
            self._applied[cmd.seq] = cmd.u  # ahead of the state it answers
            for seq in sorted(self._applied)[:-8]:  # a few ahead at most
                del self._applied[seq]

    def take_over(self, why: str) -> tuple[Command | None, list[Telemetry]]:
        """A standby becomes the active controller. Returns its answer to the last
        state (the active one may have died before answering it: a lockstep sim waits
        for it; a late duplicate is only counted by the sim) and the event."""
        if self.active:
            return None, []
        self.active = True
        self.ctl.forces_act = True
        cmd, self._shadow = self._shadow, None
        return cmd, [("event", "took_over", f"standby controller takes over: {why}", None)]

    def set_delay(self, steps: int, why: str) -> list[Telemetry]:
        """The link's delay is ``steps`` control periods from now on, as told (the sim's
        ``link_delay_s``; 0 = none): compensated at least, and the period the rig
        applies each command from (``Command.delay_steps``)."""
        if steps < 0:
            raise ValueError(f"delay steps must be >= 0 (got {steps})")
        if steps == self._link_told:
            return []
        self._link_told = steps
        self._set_link_floor()
        reason = f"delay compensation: {steps} control periods ({why})"
        return [("event", "config_applied", reason, None)]

    def set_link_delay(self, steps: int) -> None:
        """The link's delay measured from its round trips is ``steps`` control periods
        (:mod:`antisway.link_delay`): compensated at least, as the told one (the larger
        of the two), and tagged on the commands (the status's ``delay_steps`` shows the
        whole delay compensated)."""
        self._link_measured = steps
        self._set_link_floor()

    def _set_link_floor(self) -> None:
        """Compensate at least the link's delay, the larger of the told and the measured
        (the controller tags its commands with it: ``Command.delay_steps``)."""
        self.ctl.set_delay_floor(max(self._link_told, self._link_measured))

    def adaptation(self) -> tuple[PlantParams | HoistModel, str] | None:
        """The model the controller offers, and why (None: none): the pole's with the
        length its estimate shows, or the crane's linearised on the rope's new length."""
        plant = self.ctl.plant_estimate()
        if plant is None:
            return None
        if isinstance(plant, HoistModel):
            return plant, (
                f"the rope is near {plant.length:.4g} m: the MPC is linearised there "
                f"(it was at {self.ctl.model.length:.4g} m)"
            )
        return plant, (
            f"plan.adapt_length: the sway shows a pole length of {plant.l:.4g} m "
            f"(the model had {self.ctl.plant.l:.4g} m)"
        )

    def apply(self, cfg: Config, tuning: Tuning, reason: str) -> list[Telemetry]:
        """Switch to ``cfg`` and its prepared re-tune (from ``ctl.prepare``) between steps."""
        self.ctl.apply(tuning)
        self.cfg = cfg
        return [("event", "config_applied", reason, None)]


def telemetry_message(item: Telemetry, seq: int, t_now: float, cfg: Config) -> Any:
    """The bus message of a telemetry item, numbered ``seq``; ``t_now`` (the last sim
    time, s) stamps events."""
    kind, *rest = item
    if kind == "event":
        name, reason, topic = rest
        return Event(seq=seq, t=t_now, source="controller", kind=name, topic=topic, reason=reason)
    if kind == "estimate":
        t, acts_at, x, disturbance, length = rest
        return Estimate(
            seq=seq,
            t=t,
            x=x.tolist(),
            acts_at=acts_at,
            disturbance=disturbance,
            length=None if length is None else length[0],
            length_std=None if length is None else length[1],
        )
    if kind == "reference":
        t, p, v, a, done = rest
        return ReferenceSample(
            seq=seq,
            t=t,
            position=p.tolist(),
            velocity=v.tolist(),
            acceleration=a.tolist(),
            done=done,
        )
    if kind == "plan":
        t, dt, predict = rest
        states = predict()
        rig = rig_of(cfg.plant)
        return Plan(
            seq=seq,
            t=t,
            t0=t,
            dt=dt,
            end_effector=rig.from_controller(rig.pivot(states)).tolist(),
            sphere=rig.from_controller(rig.load(states)).tolist(),
        )
    (status,) = rest
    return status.model_copy(update={"seq": seq})
