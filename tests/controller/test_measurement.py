"""The check of what a step is given (controller/measurement.py): its written-out box
(``_box``) gives the plain comparisons' verdict (``_within``) on any values, and a check
of samples takes the same samples and refuses the same ones with the same error as the
plain check (one comparison after another, as it was written before issue 20)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller import AntiSwayController
from controller.measurement import MAX_RATE, MeasurementCheck, _box, _refuse, _within
from model import NX
from model.sensors import CHANNELS, Sample
from tests.helpers import config

LOWS, HIGHS = (-1.0, -2.0, -MAX_RATE), (1.0, 0.5, MAX_RATE)
#: Values at and beside the bounds, and no numbers.
EDGES = [-MAX_RATE, -2.0, -1.0, 0.5, 1.0, MAX_RATE, 0, 1, math.nan, math.inf, -math.inf]


def _check() -> MeasurementCheck:
    cfg = config("default.yaml")
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    return MeasurementCheck(ctl.settings, ctl.model)


def _plain_samples(check: MeasurementCheck, t: float, y) -> tuple[Sample, ...]:
    """The check of samples as it was: every comparison in turn (``_within``)."""
    out = []
    latest = t + check._dt
    for sample in y:
        bounds = check._bounds.get(sample.channel) if isinstance(sample, Sample) else None
        if bounds is None:
            raise ValueError(f"not a sensor sample: {sample!r}")
        lows, highs = bounds[0], bounds[1]
        values = sample.values
        if not (
            len(values) == len(lows)
            and _within(lows, values, highs)
            and math.isfinite(sample.t)
            and sample.t <= latest
        ):
            _refuse(sample, lows, latest, t)
        out.append(sample)
    return tuple(out)


def _outcome(call):
    """What a call returns, or the type and message of what it raises."""
    try:
        return call()
    except Exception as e:
        return type(e), str(e)


@given(st.lists(st.one_of(st.sampled_from(EDGES), st.floats()), min_size=2, max_size=4))
def test_the_written_out_box_gives_the_plain_comparisons_verdict(values):
    within = _outcome(lambda: _within(LOWS, values, HIGHS)) is True
    for with_length, fits in ((True, len(values) == 3), (False, len(values) >= 3)):
        box = _box(LOWS, HIGHS, with_length)
        assert (_outcome(lambda: box(values)) is True) == (fits and within)  # noqa: B023


SAMPLE_CASES = {
    "good": [Sample("position", 0.0, (0.1, 0.0, 0.0)), Sample("sway", -0.01, (0.0, 0.01))],
    "ints": [Sample("velocity", 0.0, (0, 1, 0))],
    "short": [Sample("position", 0.0, (0.1, 0.0))],
    "long": [Sample("sway", 0.0, (0.0, 0.0, 0.0))],
    "nan": [Sample("position", 0.0, (0.1, math.nan, 0.0))],
    "inf": [Sample("velocity", 0.0, (math.inf, 0.0, 0.0))],
    "beyond": [Sample("velocity", 0.0, (0.0, 2 * MAX_RATE, 0.0))],
    "beyond, then no number": [Sample("position", 0.0, (1e9, "a", 0.0))],
    "no number": [Sample("position", 0.0, (0.0, "a", 0.0))],
    "None": [Sample("sway", 0.0, (None, 0.0))],
    "an array": [Sample("sway", 0.0, np.zeros((2, 2)))],
    "late": [Sample("position", 0.5, (0.0, 0.0, 0.0))],
    "time NaN": [Sample("position", math.nan, (0.0, 0.0, 0.0))],
    "time inf": [Sample("position", -math.inf, (0.0, 0.0, 0.0))],
    "time no number": [Sample("position", "0", (0.0, 0.0, 0.0))],
    "unknown channel": [Sample("force", 0.0, (0.0, 0.0, 0.0))],
    "no sample": [Sample("position", 0.0, (0.0, 0.0, 0.0)), (0.0, 0.0)],
}


@pytest.mark.parametrize("case", SAMPLE_CASES)
def test_samples_are_taken_and_refused_as_by_the_plain_check(case):
    check = _check()
    y = SAMPLE_CASES[case]
    got = _outcome(lambda: check.samples(0.0, y))
    assert got == _outcome(lambda: _plain_samples(check, 0.0, y))
    assert (got == tuple(y)) == (case in ("good", "ints"))


@given(st.lists(st.one_of(st.sampled_from(EDGES), st.floats()), min_size=NX, max_size=NX))
def test_a_state_holds_as_by_the_plain_comparisons(values):
    check = _check()
    assert check.holds(values) == _within(check._lows, values, check._highs)
    for name, part in CHANNELS.items():  # each channel's part, as a sample of it
        sample = Sample(name, 0.0, tuple(values[part]))
        got = _outcome(lambda: check.samples(0.0, [sample]))  # noqa: B023 (called at once)
        assert got == _outcome(lambda: _plain_samples(check, 0.0, [sample]))  # noqa: B023
