"""The bus's message types: one pydantic model per topic, which both encodes and validates.

Every message is a compact JSON object with ``v`` (schema version, always 1), ``seq``
(a sequence number >= 0) and ``t`` (simulation time, s). Vectors are JSON arrays in
SI units; the state is in DESIGN.md's order
``[x_A, y_A, z_A, ẋ_A, ẏ_A, ż_A, x_AB, y_AB, ẋ_AB, ẏ_AB]`` (a hoisting crane's
``[x_T, y_T, L, ẋ_T, ẏ_T, L̇, ...]``, L the rope length). Points (``target``,
``reference``, ``plan``, ``status.target``) are in the rig's target frame
(antisway/rig.py): the world frame for the poles; for a hoisting crane, measured from
where its load hangs at rest at the start.

Named kinds (control laws, fault kinds, event kinds) are ``Literal`` types defined once
(``controller.ControlLaw``, ``sim.FaultKind``, :data:`ControllerFault`, :data:`EventKind`):
a message with another kind is refused at decode, and the JSON schema lists the allowed
values.

Decoding is strict: extra keys, missing keys, NaN or ±inf, wrong vector lengths and
wrong types (a string or ``true`` where a number belongs, ``1.0`` where an integer
belongs) are all rejected with a :class:`MessageError` that names the field. Huge but
finite numbers are valid messages (the sim saturates a huge force; it is not a
malformed one). Building a message in Python is lax (a tuple, a list or numpy floats
all work) but still validated.

    msg = decode(Command, payload)   # raises MessageError
    payload = encode(msg)            # bytes, compact JSON

One module (a little over 350 lines) on purpose: it is the wire format, every topic's
model and the one codec, so that a schema question has one place to look.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import cache
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from antisway.metrics import spread
from controller import ControlLaw, ReferenceLimits
from controller.settings import MAX_AHEAD
from model.sensors import CHANNELS, Sample
from sim import FaultKind

#: The schema version every message carries.
SCHEMA_VERSION = 1

Finite = Annotated[float, Field(allow_inf_nan=False)]
# Variable-length tuples with length bounds, so a wrong length says "should have at
# least 3 items" rather than "u.2: Field required".
Vec3 = Annotated[tuple[Finite, ...], Field(min_length=3, max_length=3)]
StateVector = Annotated[tuple[Finite, ...], Field(min_length=10, max_length=10)]
#: Which daemon sent an event.
NodeName = Literal["sim", "controller"]


class MessageError(ValueError):
    """A payload that is not a valid message of the expected topic; the text says why."""


class Message(BaseModel):
    """Fields every message has: schema version ``v``, ``seq`` >= 0 and sim time ``t``, s."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    v: Literal[1] = SCHEMA_VERSION
    seq: Annotated[int, Field(ge=0)]
    t: Finite


Vec2 = Annotated[tuple[Finite, ...], Field(min_length=2, max_length=2)]


class _SensorSample(BaseModel):
    """One sensor sample: its ``channel``, the time ``t`` it was measured at (s, sim time)
    and its ``values`` (SI: m, m/s); one model per channel, so that pydantic's core
    checks each channel's number of values."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    t: Finite

    def sample(self) -> Sample:
        """As the controller takes it (model.sensors.Sample)."""
        return Sample(self.channel, self.t, self.values)


class PositionSample(_SensorSample):
    """``position``: the end-effector's [x, y, z], m."""

    channel: Literal["position"]
    values: Vec3


class VelocitySample(_SensorSample):
    """``velocity``: the end-effector's [ẋ, ẏ, ż], m/s."""

    channel: Literal["velocity"]
    values: Vec3


class SwaySample(_SensorSample):
    """``sway``: the sphere's offset from the pivot [x_AB, y_AB], m."""

    channel: Literal["sway"]
    values: Vec2


class SwayRateSample(_SensorSample):
    """``sway_rate``: the offset's rate [ẋ_AB, ẏ_AB], m/s."""

    channel: Literal["sway_rate"]
    values: Vec2


#: A sample of any channel, told apart by its ``channel``.
SensorSample = Annotated[
    PositionSample | VelocitySample | SwaySample | SwayRateSample, Field(discriminator="channel")
]
_SAMPLE_TYPES = {
    "position": PositionSample,
    "velocity": VelocitySample,
    "sway": SwaySample,
    "sway_rate": SwayRateSample,
}


def sample_message(sample: Sample) -> _SensorSample:
    """The wire form of a sensor sample (model.sensors.Sample)."""
    return _SAMPLE_TYPES[sample.channel](channel=sample.channel, t=sample.t, values=sample.values)


class State(Message):
    """``state``: what the rig's sensors delivered at step ``seq`` = k (time ``t``).

    Attributes:
        samples: the samples that arrived at this step, each stamped with the time it
            was measured at (a late one is older than ``t``); channels that are not due
            this step, or lost, are absent.
        fault: the simulator's fault kind once it has stopped integrating, else None.
    """

    samples: tuple[SensorSample, ...] = ()
    fault: FaultKind | None = None

    def measurement(self) -> tuple[Sample, ...]:
        """The samples as the controller takes them."""
        return tuple(s.sample() for s in self.samples)

    @classmethod
    def perfect(cls, seq: int, t: float, x, fault: FaultKind | None = None) -> State:
        """What a perfect sensor of the whole state x (10,) sends at t: every channel,
        exact, measured now."""
        values = [float(v) for v in x]
        samples = [
            sample_message(Sample(name, t, tuple(values[part]))) for name, part in CHANNELS.items()
        ]
        return cls(seq=seq, t=t, samples=samples, fault=fault)


class Truth(Message):
    """``truth``: the simulator's true state at step ``seq`` = k, published beside
    ``state`` for metrics, plots and tools (a real rig has none; the controller never
    reads it).

    Attributes:
        x: the 10 state values, DESIGN.md's order, SI units.
        fault: the simulator's fault kind once it has stopped integrating, else None.
    """

    x: StateVector
    fault: FaultKind | None = None


class Estimate(Message):
    """``estimate``: the controller's state estimate, at the time its command acts.

    Attributes:
        x: the 10 estimated state values, DESIGN.md's order, SI units.
        acts_at: when the command sent with it acts (the state's ``t`` plus the delay
            compensated), s; ``x`` is the estimate for that time.
        disturbance: the estimated [d_u x, y, z, d_s x, y], N.
        length: the pole length the samples show, m, and its standard deviation
            ``length_std``, m (None before the estimate has any).
    """

    x: StateVector
    acts_at: Finite
    disturbance: Annotated[tuple[Finite, ...], Field(min_length=5, max_length=5)]
    length: Finite | None = None
    length_std: Finite | None = None


#: The largest command delay a command may say it compensated, control periods.
MAX_COMMAND_DELAY = 1000


class Command(Message):
    """``cmd``: the force (or speed setpoint) answering the state with the same ``seq``.

    Attributes:
        u: total end-effector force [u_x, u_y, u_z], N (gravity not pre-compensated); the
            hoisting crane's [F_x, F_y, F_w]; with ``mode: speed`` the drives' speed
            setpoints instead, m/s (the crane's trolley speeds and the rope's L̇).
        mode: what ``u`` and ``ahead`` carry, ``"force"`` or ``"speed"``
            (``controller.drive.mode``); a rig whose drives take the other
            (``sim.actuator.mode``) refuses it.
        law: which control law produced it: ``"mpc"``, ``"shifted"`` or ``"lqr"``.
        solve_time_us: OSQP's own solve time for this step, µs (optional).
        iterations: OSQP's ADMM iterations for this step (optional).
        source: the sending controller's Zenoh session id, ``str(session.info.zid())``;
            the sim applies only the commands of the controller whose liveliness token
            ``alive/controller/<zid>`` holds the rig (:func:`antisway.bus.publish` fills
            it in from the publisher when empty).
        delay_steps: the link's part of the delay the controller compensated, control
            periods (the periods a command takes to reach the rig): the rig applies
            ``u`` from the period that starts at state ``seq + delay_steps``; the drives'
            own dead time, the rest of what the controller compensates (its status's
            ``delay_steps``), follows there.
        ahead: the forces (setpoints) the controller planned for the periods after ``u``'s (at
            most :data:`MAX_AHEAD`): a period that no fresh command reaches in time (a
            late or a lost one) gets its planned force from the newest command taken,
            the last of them after they run out; without them (empty) the rig holds
            ``u``.
    """

    u: Vec3
    law: ControlLaw
    mode: Literal["force", "speed"] = "force"
    solve_time_us: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    iterations: Annotated[int, Field(ge=0)] | None = None
    source: str = ""
    delay_steps: Annotated[int, Field(ge=0, le=MAX_COMMAND_DELAY)] = 0
    ahead: Annotated[tuple[Vec3, ...], Field(max_length=MAX_AHEAD)] = ()


class Target(Message):
    """``target``: move the end-effector (a hoisting crane's load) to ``position`` (m, the
    target frame), at rest.

    The move starts at the first state whose sim time reaches ``t`` (at once if ``t``
    has passed, e.g. ``t = 0``), so a scenario can send its targets ahead of time and a
    lockstep run stays reproducible.

    The optional per-move limits (per axis) replace the controller's reference limits
    for this move: ``velocity`` m/s, ``acceleration`` m/s², ``jerk`` m/s³.
    """

    position: Vec3
    velocity: Vec3 | None = None
    acceleration: Vec3 | None = None
    jerk: Vec3 | None = None

    def limits(self, configured: ReferenceLimits) -> ReferenceLimits | None:
        """The reference limits of this move: ``configured`` with the ones this target
        gives; None if it gives none. A SettingsError for a limit that is not > 0."""
        given = {
            name: getattr(self, name)
            for name in ("velocity", "acceleration", "jerk")
            if getattr(self, name) is not None
        }
        return dataclasses.replace(configured, **given) if given else None


class ReferenceSample(Message):
    """``reference``: the controller's current reference sample.

    Attributes:
        position: m. velocity: m/s. acceleration: m/s² (each [x, y, z]).
        done: the reference has reached its target.
    """

    position: Vec3
    velocity: Vec3
    acceleration: Vec3
    done: bool


class Plan(Message):
    """``plan``: the MPC's predicted trajectory.

    Attributes:
        t0: sim time of the first sample, s.
        dt: time between samples, s (> 0).
        end_effector: predicted end-effector positions [x, y, z], m.
        sphere: predicted sphere positions [x, y, z], m (both in the target frame; a
            hoisting crane's trolley and load).
    """

    t0: Finite
    dt: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    end_effector: tuple[Vec3, ...]
    sphere: tuple[Vec3, ...]


class FaultInfo(BaseModel):
    """A simulator fault: ``kind`` (e.g. ``"fall"``), a human ``reason``, sim time ``t``, s."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: FaultKind
    reason: str
    t: Finite


class Percentiles(BaseModel):
    """The ``median`` and ``p99`` of a duration over one status period, µs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    median: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    p99: Annotated[float, Field(ge=0, allow_inf_nan=False)]

    @classmethod
    def of(cls, values_us: Sequence[float]) -> Percentiles | None:
        """Median and p99 of ``values_us`` (negative ones count as 0), None for none."""
        if not len(values_us):
            return None
        median, p99, _ = spread(np.maximum(values_us, 0.0))
        return cls(median=median, p99=p99)


#: The most round trips one sim status carries (``SimStatus.round_trips_us``).
MAX_ROUND_TRIPS = 10_000


class SimStatus(Message):
    """``status`` from the sim node (``node = "sim"``).

    Attributes:
        mode: ``realtime`` or ``lockstep``.
        rate_hz: steps per second achieved since the previous status, Hz.
        commands_received: valid commands applied so far.
        commands_rejected: malformed commands (bad JSON, types, values, lengths).
        commands_late: well-formed commands whose ``seq`` was stale or unknown.
        fault: the simulator's fault, None while it integrates.
        safe_action: the safe action is applied (the inverted pole held upright by the
            rig's own LQR, the hanging load braked: sim/safe_action.py) because commands
            timed out or have not started yet.
        controller: the Zenoh session id of the controller the rig is bound to (the
            oldest live ``alive/controller/<zid>`` token), None while there is none.
        commands_foreign: well-formed commands from any other source, refused.
        commands_dropped: commands the simulated link dropped (``sim.link.drop``).
        link_drop: ``sim.link.drop``, the share of commands dropped on purpose.
        link_delay_s: ``sim.link.delay_s``, the delay added to every command, s.
        jitter_us: realtime only: how late the steps started after their absolute
            deadlines since the previous status, µs (None in lockstep or before a step).
        overruns: realtime only: steps that started more than a whole period late, so far;
            each re-anchors the schedule (no burst to catch up).
        overrun_s: the schedule time those re-anchors gave up, so far, s (sim time lags
            the wall clock by this much since the start, plus the current lateness).
        round_trips_us: the loop's round trips as the sim sees them, each command taken
            since the previous status: its put of state k → its receipt of the command
            answering k, µs (at most :data:`MAX_ROUND_TRIPS`, the newest).
    """

    node: Literal["sim"] = "sim"
    mode: Literal["realtime", "lockstep"]
    rate_hz: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    commands_received: Annotated[int, Field(ge=0)]
    commands_rejected: Annotated[int, Field(ge=0)]
    commands_late: Annotated[int, Field(ge=0)]
    fault: FaultInfo | None
    safe_action: bool
    controller: str | None = None
    commands_foreign: Annotated[int, Field(ge=0)] = 0
    commands_dropped: Annotated[int, Field(ge=0)] = 0
    link_drop: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0
    link_delay_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    jitter_us: Percentiles | None = None
    round_trips_us: Annotated[
        list[Annotated[float, Field(ge=0, allow_inf_nan=False)]],
        Field(max_length=MAX_ROUND_TRIPS),
    ] = []
    overruns: Annotated[int, Field(ge=0)] = 0
    overrun_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0


#: The controller node's own fault: no state for ``controller.state_timeout_s``.
ControllerFault = Literal["state_timeout"]


class ControllerStatus(Message):
    """``status`` from the controller node (``node = "controller"``).

    The last step's solver fields are None before the first step; the percentiles
    are over the steps since the previous status (None if there were none).

    Attributes:
        law: the law of the last step: ``"mpc"``, ``"shifted"`` or ``"lqr"``.
        osqp_status: OSQP's status string of the last step.
        iterations: ADMM iterations of the last step.
        solve_time_us: OSQP's own solve time.
        step_time_us: state received → command sent, in the node (decode, step, encode).
        steps: states answered so far.
        missed_deadlines: steps whose step time exceeded controller.dt, so far.
        states_rejected: malformed or non-finite states, so far (never answered).
        targets_rejected: malformed or refused targets, so far.
        fault: the node's fault, e.g. ``"state_timeout"``; None while states flow.
        target: where the reference ends, m [x, y, z] (the target frame; before the
            first state, the rest the frame starts at: zeros).
        reference_done: the reference has reached its target.
        active: the constraint groups binding at the last step (force, sway, ...).
        slack: the last step's largest soft-constraint violation, fraction of its limit.
        disturbance: the estimator's [d_u x, y, z (end-effector force offsets), d_s x, y
            (horizontal force on the sphere)], N; zeros with the estimator off.
        skipped_states: states left unanswered because a newer one had arrived before
            the node was free (it answers the newest), so far; a standby steps every
            state in order and skips only beyond a second's backlog.
        standby: a hot standby (``antisway controller --standby``): it follows the
            states but sends no command until the active controller's token goes away.
        delay_steps: the command delay compensated, control periods (0 = off).
    """

    node: Literal["controller"] = "controller"
    law: ControlLaw | None
    osqp_status: str | None
    iterations: Annotated[int, Field(ge=0)] | None
    solve_time_us: Percentiles | None
    step_time_us: Percentiles | None
    steps: Annotated[int, Field(ge=0)]
    missed_deadlines: Annotated[int, Field(ge=0)]
    states_rejected: Annotated[int, Field(ge=0)]
    targets_rejected: Annotated[int, Field(ge=0)]
    fault: ControllerFault | None
    target: Vec3
    reference_done: bool
    active: tuple[str, ...]
    slack: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    disturbance: Annotated[tuple[Finite, ...], Field(min_length=5, max_length=5)]
    skipped_states: Annotated[int, Field(ge=0)] = 0
    standby: bool = False
    delay_steps: Annotated[int, Field(ge=0)] = 0


Status = Annotated[SimStatus | ControllerStatus, Field(discriminator="node")]

EventKind = Literal[
    "bad_message",
    "fault",
    "command_timeout",
    "target_rejected",
    "config_rejected",
    "config_applied",
    "restart_required",
    "state_timeout",
    "state_resumed",
    "foreign_command",
    "controller_bound",
    "took_over",
]


class Event(Message):
    """``events``: something a person should know about, once per occurrence.

    Attributes:
        source: the node that saw it.
        kind: what happened.
        topic: the topic of the message concerned, if any.
        reason: a short human explanation.
    """

    source: NodeName
    kind: EventKind
    topic: str | None = None
    reason: str


#: The message type of every topic under ``antisway/<rig>/``.
TOPICS: dict[str, Any] = {
    "state": State,
    "truth": Truth,
    "estimate": Estimate,
    "cmd": Command,
    "target": Target,
    "reference": ReferenceSample,
    "plan": Plan,
    "status": Status,
    "events": Event,
}


@cache
def _adapter(kind: Any) -> TypeAdapter:
    return TypeAdapter(kind)


def _where(loc: tuple) -> str:
    return ".".join(str(part) for part in loc) or "message"


def decode(kind: Any, payload: bytes | bytearray | str) -> Any:
    """Parse and validate ``payload`` (JSON) as a message of type ``kind``.

    ``kind`` is a model class (e.g. :class:`Command`) or a union such as :data:`Status`.
    Raises :class:`MessageError` naming the first offending field(s).
    """
    try:  # the validator TypeAdapter.validate_json calls, without its wrapper (1 µs)
        msg = _adapter(kind).validator.validate_json(payload, strict=True)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        reasons = [f"{_where(e['loc'])}: {e['msg']}" for e in errors[:3]]
        more = f" (+{len(errors) - 3} more)" if len(errors) > 3 else ""
        raise MessageError("; ".join(reasons) + more) from None
    if "v" not in msg.model_fields_set:
        raise MessageError("v: Field required")
    return msg


def encode(msg: BaseModel) -> bytes:
    """The compact JSON bytes of ``msg``: the serializer ``msg.model_dump_json()`` calls,
    with its defaults, taken as bytes (no str made and encoded again: 1 µs less)."""
    return msg.__pydantic_serializer__.to_json(msg)
