"""The rig's sensors: samples of the true state at each channel's rate, late, noisy,
quantised and sometimes lost (model.sensors describes them). They read the state layout
(10,) of every plant: the position channel reads [x_A, y_A, z_A], or on the hoisting crane
[x_T, y_T, L] (the trolley's encoders and the winch's).

A channel samples at the first step at or after each multiple of its period (every
step at rate 0), adds white noise, rounds to its quantum, loses a sample with its
dropout probability and delivers it at the first step at or after its measurement
time plus its latency. A sample keeps the time it was measured at. The sway's noise and
quantum are angles: applied to the pole's projected angles, then turned into the
offset with the true length (the rope's at the sample, on the crane); the sway rate's, to
the offset's rate as l·(rad/s).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from model.geometry import SWAY, sway_angle_values, sway_offset_values
from model.sensors import CHANNELS, Channel, Sample, Sensors

#: Times within this fraction of a step of a sample or delivery time count as on it.
_TOLERANCE = 1e-6


@dataclass(frozen=True, slots=True)
class _Reading:
    """How one channel reads the state, fixed for the run.

    Attributes:
        name: the channel.
        start, stop: its entries of the state.
        period: between samples, s.
        latency: from measurement to arrival, s.
        noise: standard deviation of the noise in the reading's unit (m, m/s, rad, or
            rad/s for the sway rate, scaled by the length to m/s), 0 = none.
        quantum: resolution in the same unit, 0 = none.
        dropout: share of the samples lost.
        angular: the noise and the quantum are the pole's projected angles' (the sway).
        per_length: the noise and the quantum are to be scaled by the length (the sway rate).
    """

    name: str
    start: int
    stop: int
    period: float
    latency: float
    noise: float
    quantum: float
    dropout: float
    angular: bool
    per_length: bool

    @classmethod
    def of(cls, name: str, channel: Channel, dt: float) -> _Reading:
        part = CHANNELS[name]
        return cls(
            name=name,
            start=part.start,
            stop=part.stop,
            period=1.0 / channel.rate_hz if channel.rate_hz > 0 else dt,
            latency=channel.latency_s,
            noise=channel.std,
            quantum=channel.quantum,
            dropout=channel.dropout,
            angular=name == "sway" and (channel.std > 0 or channel.quantum > 0),
            per_length=name == "sway_rate",
        )


def _arrival(item: tuple[float, Sample]) -> float:
    return item[0]


def _rounded(values: list[float], quantum: float) -> list[float]:
    """``values`` rounded to multiples of ``quantum``, halves to even, a zero keeping its
    sign: numpy's ``round(values / quantum) * quantum``, in Python floats."""
    return [math.copysign(round(v / quantum), v) * quantum for v in values]


class SensorModel:
    """The sensors of one rig, fed with its true state once per step.

    Args:
        sensors: the rig's sensors (the truth's, not what the controller is told).
        length: the true pole's or rope's length, m, in a state (10,) (the sway channels
            measure angles of it).
        dt: the sim's step, s.
        rng: the sensor noise's random stream.
    """

    def __init__(
        self,
        sensors: Sensors,
        length: Callable[[np.ndarray], float],
        dt: float,
        rng: np.random.Generator,
    ):
        self._readings = [
            _Reading.of(name, channel, dt) for name, channel in sensors.measured().items()
        ]
        self._length = length
        self._eps = _TOLERANCE * dt
        self._rng = rng
        self._next = [0.0] * len(self._readings)  # next sample time per channel, s
        self._in_flight: deque[tuple[float, Sample]] = deque()  # (arrival, sample)
        self.delivered: tuple[Sample, ...] = ()

    def observe(self, t: float, x: np.ndarray) -> tuple[Sample, ...]:
        """Sample the true state x (10,) at time t where a channel is due, and return
        (and keep as :attr:`delivered`) the samples that arrive at t."""
        eps = self._eps
        values = x.tolist()
        due, queue = self._next, self._in_flight
        for i, reading in enumerate(self._readings):
            if t < due[i] - eps:
                continue
            after_due, after_now = due[i] + reading.period, t + reading.period - eps
            due[i] = after_now if after_now > after_due else after_due
            measured = self._measured(reading, x, values)
            if reading.dropout > 0 and self._rng.random() < reading.dropout:
                continue
            # Queued by arrival time (channels of different latencies interleave), after
            # those that arrive at the same time.
            item = (t + reading.latency, Sample(reading.name, t, measured))
            if not queue or queue[-1][0] <= item[0]:
                queue.append(item)
            else:
                bisect.insort_right(queue, item, key=_arrival)
        now = t + eps
        if queue and queue[0][0] <= now:
            out = []
            while queue and queue[0][0] <= now:
                out.append(queue.popleft()[1])
            self.delivered = tuple(out)
        else:
            self.delivered = ()
        return self.delivered

    def _measured(self, reading: _Reading, x: np.ndarray, values: list[float]) -> tuple:
        """The channel's reading of the true state x (10,) (``values``: the same as
        floats): noise, then quantisation; the sway's on its angles."""
        if reading.angular:
            return self._measured_sway(reading, x, values)
        out = values[reading.start : reading.stop]
        scale = self._length(x) if reading.per_length else 1.0
        if reading.noise > 0:
            noise = self._rng.standard_normal(len(out)).tolist()
            std = scale * reading.noise
            out = [v + std * n for v, n in zip(out, noise, strict=True)]
        if reading.quantum > 0:
            out = _rounded(out, scale * reading.quantum)
        return tuple(out)

    def _measured_sway(self, reading: _Reading, x: np.ndarray, values: list[float]) -> tuple:
        """The sway's reading: its projected angles, noisy and quantised, as offsets."""
        length = self._length(x)
        angles = sway_angle_values(values[SWAY], length)
        if reading.noise > 0:
            noise = self._rng.standard_normal(2).tolist()
            angles = [a + reading.noise * n for a, n in zip(angles, noise, strict=True)]
        if reading.quantum > 0:
            angles = _rounded(angles, reading.quantum)
        return sway_offset_values(angles, length)
