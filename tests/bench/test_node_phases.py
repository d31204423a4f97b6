"""The node's phase breakdown (bench/node_phases.py) times every phase of the state's
path on both shipped configurations, through a real Zenoh put."""

from __future__ import annotations

import numpy as np

from bench.node_phases import PHASES, retarget_costs, run


def test_every_phase_is_timed_for_every_state():
    phases = run("config/default.yaml", states=40)
    assert list(phases) == list(PHASES)
    for name in PHASES:
        assert phases[name].shape == (40,) and np.all(phases[name] >= 0.0), name
    for name in ("decode", "estimator", "step, the rest", "encode cmd", "put cmd"):
        assert np.median(phases[name]) > 0.0, name  # it ran, and was timed


def test_every_retarget_is_timed_on_both_paths():
    costs = retarget_costs("config/hanging.yaml", moves=3)
    assert {name: v.shape for name, v in costs.items()} == {
        "inline": (3,),
        "prepare + adopt": (3,),
        "planner thread": (3,),
    }
    assert all(np.all(v > 0.0) for v in costs.values())
