"""The hoisting crane with the crane camera and an untold delay (bench/hoist_sensing.py):
the shipped config/crane_hoist.yaml controller, drives in speed mode, in the plain library
loop with the simulated crane's sensors, on a hoist-and-travel move."""

from __future__ import annotations

import math

from bench.hoist_peers import SCENARIOS
from bench.hoist_sensing import run_case
from bench.quality import MAX_RATIO, MAX_RESIDUAL_DEG


def test_the_camera_crane_lifts_while_travelling_within_the_bar_with_two_untold_periods():
    lift = next(s for s in SCENARIOS if s.name == "lift while travelling")
    metrics, plain = run_case(lift, 1.3, "crane_camera", 2)
    assert metrics.fault is None
    assert math.isfinite(metrics.settle_ratio) and metrics.settle_ratio <= MAX_RATIO
    assert metrics.residual_deg <= MAX_RESIDUAL_DEG
    assert metrics.length_max / metrics.length_min >= 2.0  # the rope changed 2.5×
    assert plain > 0
