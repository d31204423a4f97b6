"""The rig's sensors: samples of the true state at each channel's rate, late, noisy,
quantised and sometimes lost (model.sensors describes them).

A channel samples at the first step at or after each multiple of its period (every
step at rate 0), adds white noise, rounds to its quantum, loses a sample with its
dropout probability and delivers it at the first step at or after its measurement
time plus its latency. A sample keeps the time it was measured at. The sway's noise and
quantum are angles: applied to the pole's projected angles, then turned into the
offset with the true length; the sway rate's, to the offset's rate as l·(rad/s).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from model import POS, SWAY, SWAY_RATE, VEL
from model.geometry import sway_angles, sway_offsets
from model.sensors import Sample, Sensors

#: Times within this fraction of a step of a sample or delivery time count as on it.
_TOLERANCE = 1e-6


class SensorModel:
    """The sensors of one rig, fed with its true state once per step.

    Args:
        sensors: the rig's sensors (the truth's, not what the controller is told).
        length: the true pole length, m (the sway channels measure angles of it).
        dt: the sim's step, s.
        rng: the sensor noise's random stream.
    """

    def __init__(self, sensors: Sensors, length: float, dt: float, rng: np.random.Generator):
        self._channels = sensors.measured()
        self._length = length
        self._dt = dt
        self._rng = rng
        self._next = dict.fromkeys(self._channels, 0.0)  # next sample time per channel, s
        self._in_flight: deque[tuple[float, Sample]] = deque()  # (arrival, sample)
        self.delivered: tuple[Sample, ...] = ()

    def observe(self, t: float, x: np.ndarray) -> tuple[Sample, ...]:
        """Sample the true state x (10,) at time t where a channel is due, and return
        (and keep as :attr:`delivered`) the samples that arrive at t."""
        eps = _TOLERANCE * self._dt
        for name, channel in self._channels.items():
            if t < self._next[name] - eps:
                continue
            period = 1.0 / channel.rate_hz if channel.rate_hz > 0 else self._dt
            self._next[name] = max(self._next[name] + period, t + period - eps)
            values = self._measured(name, channel, x)
            if channel.dropout > 0 and self._rng.random() < channel.dropout:
                continue
            sample = Sample(name, t, tuple(values.tolist()))
            self._insert(t + channel.latency_s, sample)
        out = []
        while self._in_flight and self._in_flight[0][0] <= t + eps:
            out.append(self._in_flight.popleft()[1])
        self.delivered = tuple(out)
        return self.delivered

    def _insert(self, arrival: float, sample: Sample) -> None:
        """Queue a sample by arrival time (channels of different latencies interleave)."""
        queue = self._in_flight
        if not queue or queue[-1][0] <= arrival:
            queue.append((arrival, sample))
            return
        items = sorted([*queue, (arrival, sample)], key=lambda item: item[0])
        queue.clear()
        queue.extend(items)

    def _measured(self, name: str, channel, x: np.ndarray) -> np.ndarray:
        """The channel's reading of the true state x (10,): noise, then quantisation."""
        scale = self._length if name == "sway_rate" else 1.0
        if name == "sway" and channel.std == 0 and channel.quantum == 0:
            return x[SWAY].copy()  # exact: no round trip through the angles
        if name == "sway":
            values = sway_angles(x, self._length)
        else:
            values = x[{"position": POS, "velocity": VEL, "sway_rate": SWAY_RATE}[name]].copy()
        if channel.std > 0:
            values += scale * channel.std * self._rng.standard_normal(values.shape)
        if channel.quantum > 0:
            step = scale * channel.quantum
            values = np.round(values / step) * step
        if name == "sway":
            values = sway_offsets(values, self._length)
        return values
