"""A slow sway sensor on an inverted pole shorter than its model (docs/benchmarks.md,
round 17's boundary): the shipped filter trusts the wrong model between two samples and
the pole falls; thirty times the process noise (the documented setting) holds it."""

from __future__ import annotations

import pytest

from antisway.closed_loop import run_loop
from tests.helpers import config

#: The pole 25 % shorter than the model's 0.5 m; the pivot read at 10 Hz, 40 ms late,
#: in 0.05° steps; two control periods (5 ms each) of delay nobody configured.
SLOW_SENSOR = [
    "sim.plant.l=0.375",
    "sensors.sway.rate_hz=10.0",
    "sensors.sway.latency_s=0.04",
    "sensors.sway.quantum=0.05",
    "sim.actuator.delay_s=0.01",
]


def _tail_deg(overrides) -> tuple[str | None, float]:
    """The fault (None) and the largest true sway over the last second of a 4 s loop."""
    cfg = config("default.yaml", [*SLOW_SENSOR, *overrides])
    trace = run_loop(cfg, (0.3, 0.0, 0.0), 4.0, allow_fault=True)
    return (trace.fault and trace.fault.kind), float(trace.sway_deg[-200:].max())


def test_thirty_times_the_process_noise_holds_the_short_pole_under_a_slow_sensor():
    fault, tail = _tail_deg(["controller.estimator.model_std=3e-3"])
    assert fault is None and tail < 0.5, (fault, tail)


@pytest.mark.xfail(strict=True, reason="known limit: the shipped filter, docs/benchmarks.md")
def test_the_shipped_filter_holds_the_short_pole_under_a_slow_sensor():
    fault, tail = _tail_deg([])
    assert fault is None and tail < 0.5, (fault, tail)
