"""The node's phase breakdown (bench/node_phases.py) times every phase of the state's
path on both shipped configurations, through a real Zenoh put."""

from __future__ import annotations

import numpy as np

from bench.node_phases import PHASES, run


def test_every_phase_is_timed_for_every_state():
    phases = run("config/default.yaml", states=40)
    assert list(phases) == list(PHASES)
    for name in PHASES:
        assert phases[name].shape == (40,) and np.all(phases[name] >= 0.0), name
    for name in ("decode", "estimator", "step, the rest", "encode cmd", "put cmd"):
        assert np.median(phases[name]) > 0.0, name  # it ran, and was timed
