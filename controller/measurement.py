"""What the controller is given, checked before it acts on it.

A measured state (10,) or sensor samples must be finite numbers the rig can give: a
position within its travel (the workspace; the hoisting crane's rope: the winch's range)
extended by its own size on each side, velocities and
sway offsets and rates below MAX_RATE. Anything else is refused with a ValueError that
names what and where, before it reaches the estimator.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Callable
from typing import NoReturn

import numpy as np

from controller.plant_models import HoistModel, PoleModel
from controller.settings import ControllerSettings
from model import NX
from model.sensors import CHANNELS, Sample

#: Velocities and sway offsets/rates beyond this are not a state of the rig, m/s or m.
MAX_RATE = 100.0


class MeasurementCheck:
    """The box a measured state must lie in, for one controller's settings.

    Args:
        settings: the controller's settings (its workspace and its control period).
        model: the plant's model, whose travel bounds the position.
    """

    def __init__(self, settings: ControllerSettings, model: PoleModel | HoistModel):
        lo, hi = model.travel(settings.limits)
        self._dt = settings.dt
        low = np.r_[2 * lo - hi, np.full(NX - 3, -MAX_RATE)]
        high = np.r_[2 * hi - lo, np.full(NX - 3, MAX_RATE)]
        # as lists: the checks are plain Python (faster than numpy's calls on 10 values)
        self._lows, self._highs = low.tolist(), high.tolist()
        self._box = _box(tuple(self._lows), tuple(self._highs), with_length=False)
        self._bounds = {
            name: (self._lows[part], self._highs[part]) for name, part in CHANNELS.items()
        }
        self._boxes = {  # per channel: its values' check
            name: _box(tuple(lows), tuple(highs), with_length=True)
            for name, (lows, highs) in self._bounds.items()
        }

    def state(self, x) -> np.ndarray:
        """x as a (10,) array if it is a state this rig can be in; ValueError otherwise."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape == (NX,) and self.holds(x.tolist()):
            return x  # NaN fails every comparison, inf the box
        if x.shape != (NX,) or not np.isfinite(x).all():
            raise ValueError(f"state must be {NX} finite numbers (got {x.tolist()})")
        raise ValueError(
            f"state {x.tolist()} is not one this rig can be in: its position is beyond "
            f"the workspace by more than the workspace's size, or a rate beyond {MAX_RATE}"
        )

    def holds(self, x: list[float]) -> bool:
        """Whether a state's 10 values (floats) lie in the box (False for a NaN): the check
        of :meth:`state`, for values at hand."""
        return self._box(x)

    def samples(self, t: float, y) -> tuple[Sample, ...]:
        """What a step at time t s was given, as checked samples: a sequence of
        :class:`model.sensors.Sample`, or a state (10,), which becomes one exact sample
        per channel at t. A sample may be stamped up to one control period after t."""
        if isinstance(y, np.ndarray) or (
            isinstance(y, list | tuple) and len(y) and not isinstance(y[0], Sample)
        ):
            x = self.state(y).tolist()
            return tuple(Sample(name, t, tuple(x[part])) for name, part in CHANNELS.items())
        out = []
        latest = t + self._dt
        for sample in y:
            box = self._boxes.get(sample.channel) if isinstance(sample, Sample) else None
            if box is None:
                raise ValueError(f"not a sensor sample: {sample!r}")
            # in the box, hence finite (NaN fails every comparison), and on time: taken
            try:
                taken = box(sample.values)
            except Exception:  # not floats: the plain check's verdict or error
                taken = False
            if not (taken and math.isfinite(sample.t) and sample.t <= latest):
                _check_sample(sample, *self._bounds[sample.channel], latest, t)
            out.append(sample)
        return tuple(out)


def _within(lows: list[float], values, highs: list[float]) -> bool:
    """Whether every value lies in [low, high] (equal lengths; False for a NaN)."""
    return all(map(operator.le, lows, values)) and all(map(operator.le, values, highs))


@functools.lru_cache(maxsize=64)
def _box(
    lows: tuple[float, ...], highs: tuple[float, ...], with_length: bool
) -> Callable[..., bool]:
    """:func:`_within` of a sequence with these bounds (n floats each), written out as
    one chained comparison per value (``l0 <= v[0] <= h0 and …``, made as dataclasses
    makes its methods): a third of its time on 2–3 values, half on 10. Each value is
    compared with both its bounds before the next, so a True is :func:`_within`'s True
    (the same comparisons, all true); anything else (False, or an error where the values
    are no floats) is for :func:`_within` to judge, in its own order. ``with_length``:
    also that the sequence has n values. Kept for the bounds (compiling one takes 60 µs,
    and a re-tune makes its check anew on the control thread, mostly of the same box)."""
    n = len(lows)
    bounds = {f"l{i}": low for i, low in enumerate(lows)}
    bounds.update({f"h{i}": high for i, high in enumerate(highs)})
    compared = " and ".join(f"l{i} <= v[{i}] <= h{i}" for i in range(n))
    length = f"len(v) == {n} and " if with_length else ""
    return eval(f"lambda v: {length}{compared}", bounds)  # our own text, bounds by name


def _check_sample(
    sample: Sample, lows: list[float], highs: list[float], latest: float, t: float
) -> None:
    """The plain check of a sample of a known channel (bounds ``lows``, ``highs``; the
    latest time a step at t s takes, ``latest`` s): returns if it is taken, else raises
    the ValueError :func:`_refuse` gives."""
    values = sample.values
    if not (
        len(values) == len(lows)
        and _within(lows, values, highs)
        and math.isfinite(sample.t)
        and sample.t <= latest
    ):
        _refuse(sample, lows, latest, t)


def _refuse(sample: Sample, lows: list[float], latest: float, t: float) -> NoReturn:
    """Raise the ValueError that says why a sample of a known channel is refused (its
    values' count or finiteness, then its time, then the box; ``latest``: the latest
    time a step at t s takes, s)."""
    values = sample.values
    if len(values) != len(lows) or not all(map(math.isfinite, values)):
        raise ValueError(f"{sample.channel} sample must be {len(lows)} finite numbers: {sample}")
    if not math.isfinite(sample.t) or sample.t > latest:
        raise ValueError(f"{sample.channel} sample's time {sample.t} is not before t = {t}")
    raise ValueError(
        f"{sample.channel} sample {list(sample.values)} is not one this rig can "
        f"give: a position beyond the workspace by more than its size, or a "
        f"rate or offset beyond {MAX_RATE}"
    )
