"""The step's lean paths against their references on real runs (issue 20): the filter's
memoised one-product period (controller/estimator.py's ``_Step``) against its prediction
and correction one after the other, and the delay's identification in C
(controller/delay_kernel.py) against numpy's (controller/delay.py). On both
configurations and every sensor preset, under a delay nobody told (the identification
finds it, and the filter is run again over its history with the forces of the delay
found), a controller of the lean paths fed what the reference's closed loop measured
computes the reference's forces and estimates to 1e-9, and finds the same delays.

Fed, not in its own closed loop: the product's rounding (1e-16 of the estimate) is not
the prediction's and the correction's, and a closed loop at rest on a quantised sensor
(the pivot encoder's 0.05° steps) dithers from step to step and grows any difference
(measured: 1e-11 → 1e-9 in a second); fed the same samples the two stay within 1e-11.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller import AntiSwayController, command_delay
from controller.delay import DelayIdentifier
from controller.delay_kernel import CompiledIdentifier, load
from controller.estimator import DisturbanceEstimator
from sim import Simulator
from tests.helpers import config

#: (config, sensor preset, the untold delay s: two control periods, seconds): the
#: camera's pattern is memoised after 4–8 s (its samples 40 ms late; both plants).
LOOPS = [
    ("default.yaml", "perfect", 0.01, 3.0),
    ("default.yaml", "pivot_encoder", 0.01, 3.0),
    ("default.yaml", "crane_camera", 0.01, 8.0),
    ("hanging.yaml", "perfect", 0.04, 4.0),
    ("hanging.yaml", "pivot_encoder", 0.04, 4.0),
    ("hanging.yaml", "crane_camera", 0.04, 12.0),
]
#: A move and a move back, m.
TARGETS = [(0.0, (0.5, 0.2, 0.0)), (1.5, (0.0, 0.0, 0.0))]


def _run(cfg, seconds: float, measured=None) -> dict:
    """A controller's forces (n, 3) N, estimates (n, 15) and delays (n,) over ``seconds``
    s of a closed loop (``measured`` None) or fed ``measured``, what it measured (per
    step: t, samples), and the kinds of delay identifier it ran."""
    dt = cfg.controller.dt
    n = round(seconds / dt)
    sim = Simulator(cfg.truth, cfg.rig_sim, dt, cfg.sim_sensors) if measured is None else None
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    targets = list(TARGETS)
    out = {"u": [], "z": [], "delays": [], "measured": [], "identifiers": set()}
    for k in range(n):
        t, samples = (sim.t, sim.measure()) if measured is None else measured[k]
        while targets and targets[0][0] <= t + 1e-9:
            ctl.set_target(targets.pop(0)[1], None, t=t)
        u = ctl.step(t, samples)
        out["u"].append(u)
        out["z"].append(ctl.estimator.z.copy())
        out["delays"].append(ctl.stats.delay_steps)
        out["measured"].append((t, samples))
        out["identifiers"].add(type(ctl._delay._identifier))
        if sim is not None:
            sim.step(u)
    return {k: np.array(v) if k in ("u", "z", "delays") else v for k, v in out.items()}


@pytest.mark.skipif(load() is None, reason="no C compiler: the delay's kernel is not built")
@pytest.mark.parametrize(("name", "preset", "delay_s", "seconds"), LOOPS)
def test_the_lean_paths_give_the_reference_forces_estimates_and_delays(
    monkeypatch, name, preset, delay_s, seconds
):
    cfg = config(name, [f"sensors.preset={preset}", f"sim.actuator.delay_s={delay_s}"])
    with monkeypatch.context() as reference_paths:
        reference_paths.setattr(DisturbanceEstimator, "_stepped", lambda self, *args: None)
        reference_paths.setattr(command_delay, "IDENTIFY_BACKEND", "numpy")
        reference = _run(cfg, seconds)
    assert reference["identifiers"] == {DelayIdentifier}
    assert np.unique(reference["delays"]).size >= 2  # the delay was found, not told
    products = []
    stepped = DisturbanceEstimator._stepped

    def counted(self, *args):
        found = stepped(self, *args)
        products.append(found is not None)
        return found

    monkeypatch.setattr(DisturbanceEstimator, "_stepped", counted)
    lean = _run(cfg, seconds, reference["measured"])
    assert sum(products) > 100  # the product took periods (the camera's once memoised)
    assert lean["identifiers"] == {CompiledIdentifier}
    np.testing.assert_array_equal(lean["delays"], reference["delays"])
    np.testing.assert_allclose(lean["u"], reference["u"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(lean["z"], reference["z"], rtol=0, atol=1e-9)
