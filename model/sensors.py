"""What a rig measures: its sensor channels, their datasheets, and the samples they give.

Four channels, each a part of the state measured by its own sensor:

=============  =====================================  ======  ======  ===============
channel        what                                   values  unit    std, quantum in
=============  =====================================  ======  ======  ===============
``position``   end-effector position (axis encoders)  3       m       m
``velocity``   end-effector velocity (the drives)     3       m/s     m/s
``sway``       the sphere's offset x_AB, y_AB (a      2       m       degrees of the
               camera on the trolley, a pivot                         pole's angle
               encoder)
``sway_rate``  its rate                               2       m/s     deg/s
=============  =====================================  ======  ======  ===============

A sway sensor sees the pole's direction: its noise and its resolution are angles (a
camera's 0.1°, an encoder's counts), applied to the pole's projected angles
(model.geometry.sway_angles) before the offset is formed with the pole's length, as the
rig's sensor head does (the crane's knows its rope length from the hoist).

A :class:`Sensors` is a preset (``perfect``, ``pivot_encoder``, ``crane_camera``) with
per-channel overrides: a field left None takes the preset's value, so a YAML file says
only what differs (``sensors: {preset: crane_camera, sway: {std: 0.2}}``). The same type
is the controller's datasheet (``sensors``) and, when they differ, the simulated truth
(``sim.sensors``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Literal

from model.geometry import POS, SWAY, SWAY_RATE, VEL
from model.params import SettingsError

ChannelName = Literal["position", "velocity", "sway", "sway_rate"]
#: Every channel, in the state's order, with the state slice it measures.
CHANNELS: dict[str, slice] = {
    "position": POS,
    "velocity": VEL,
    "sway": SWAY,
    "sway_rate": SWAY_RATE,
}
#: Channels whose configured std and quantum are in degrees (deg/s), rad inside.
ANGULAR = ("sway", "sway_rate")
Preset = Literal["perfect", "pivot_encoder", "crane_camera"]


@dataclass(frozen=True, slots=True)
class Sample:
    """One measurement of one channel.

    Attributes:
        channel: which (:data:`CHANNELS`).
        t: when it was measured, s (sim time; it arrives ``latency_s`` later).
        values: position (3,) m, velocity (3,) m/s, sway offset (2,) m or its rate
            (2,) m/s.
    """

    channel: ChannelName
    t: float
    values: tuple[float, ...]


@dataclass(frozen=True)
class Channel:
    """One sensor's datasheet; None = the preset's value.

    Attributes:
        measured: whether the rig measures this channel at all.
        rate_hz: samples per second, Hz; 0 = one every control period (the rig's step).
        latency_s: from measurement to arrival, s (the sample keeps its measurement time).
        std: white noise, standard deviation, in the channel's unit (m, m/s, deg, deg/s;
            at most 1, 10, 30, 300).
        quantum: resolution: values are rounded to multiples of it (0 = none), same unit
            and bound.
        dropout: share of the samples lost, in [0, 1).
    """

    measured: bool | None = None
    rate_hz: float | None = None
    latency_s: float | None = None
    std: float | None = None
    quantum: float | None = None
    dropout: float | None = None

    def __post_init__(self) -> None:
        for name in ("rate_hz", "latency_s", "std", "quantum"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise SettingsError(name, value, "must be a finite number >= 0")
        if self.dropout is not None and not 0 <= self.dropout < 1:
            raise SettingsError("dropout", self.dropout, "must be in [0, 1)")

    def over(self, base: Channel) -> Channel:
        """This channel's set values over ``base``'s."""
        given = {f.name: getattr(self, f.name) for f in fields(self)}
        return replace(base, **{k: v for k, v in given.items() if v is not None})


#: The coarsest noise σ and quantum a channel's datasheet may give, in its unit (below):
#: beyond any real sensor of it, and where the filter's variances would overflow.
MOST_NOISE = {"position": 1.0, "velocity": 10.0, "sway": 30.0, "sway_rate": 300.0}
UNITS = {"position": "m", "velocity": "m/s", "sway": "deg", "sway_rate": "deg/s"}

_PERFECT = Channel(measured=True, rate_hz=0.0, latency_s=0.0, std=0.0, quantum=0.0, dropout=0.0)
_UNMEASURED = replace(_PERFECT, measured=False)
#: The presets' channels: a perfect sensor of the whole state at the control rate; a
#: balancing robot (axis encoders of 1 µm, the drives' speed, a pivot encoder of 0.05°
#: steps, 7200 counts per turn, at the control rate, no rate sensor); a crane (10 µm
#: encoders, the drives' speed, a camera on the trolley: 25 Hz, 40 ms late, 0.1° noise).
PRESETS: dict[str, dict[str, Channel]] = {
    "perfect": dict.fromkeys(CHANNELS, _PERFECT),
    "pivot_encoder": {
        "position": replace(_PERFECT, quantum=1e-6),
        "velocity": replace(_PERFECT, std=5e-4),
        "sway": replace(_PERFECT, quantum=0.05),
        "sway_rate": _UNMEASURED,
    },
    "crane_camera": {
        "position": replace(_PERFECT, quantum=1e-5),
        "velocity": replace(_PERFECT, std=1e-3),
        "sway": replace(_PERFECT, rate_hz=25.0, latency_s=0.04, std=0.1),
        "sway_rate": _UNMEASURED,
    },
}


@dataclass(frozen=True)
class Sensors:
    """The rig's sensors: a preset and per-channel overrides (:class:`Channel`).

    Attributes:
        preset: ``perfect`` (the whole state, every period, exact), ``pivot_encoder``
            (a balancing robot's) or ``crane_camera`` (a crane's); see :data:`PRESETS`.
        position, velocity, sway, sway_rate: what differs from the preset, per channel.
    """

    preset: Preset = "perfect"
    position: Channel = field(default_factory=Channel)
    velocity: Channel = field(default_factory=Channel)
    sway: Channel = field(default_factory=Channel)
    sway_rate: Channel = field(default_factory=Channel)

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise SettingsError("preset", self.preset, f"must be one of {sorted(PRESETS)}")
        for name, most in MOST_NOISE.items():
            given = getattr(self, name)
            for attribute in ("std", "quantum"):
                value = getattr(given, attribute)
                if value is not None and value > most:
                    unit = UNITS[name]
                    raise SettingsError(
                        f"{name}.{attribute}",
                        value,
                        f"must be at most {most:g} {unit} (no {name} sensor is that coarse)",
                    )
        if not any(self.channel(name).measured for name in ("position", "velocity")):
            raise SettingsError("position", self.position, "position or velocity must be measured")

    def channel(self, name: str) -> Channel:
        """Channel ``name`` with every value filled in (the preset's where not given),
        std and quantum in the channel's internal unit (rad, rad/s for the sway)."""
        resolved = getattr(self, name).over(PRESETS[self.preset][name])
        if name in ANGULAR:
            resolved = replace(
                resolved, std=math.radians(resolved.std), quantum=math.radians(resolved.quantum)
            )
        return resolved

    def measured(self) -> dict[str, Channel]:
        """The measured channels, resolved (:meth:`channel`), in the state's order."""
        out = {name: self.channel(name) for name in CHANNELS}
        return {name: c for name, c in out.items() if c.measured}
