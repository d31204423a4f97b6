"""The rails' end stops: whoever commands it, the end-effector stops at travel_max."""

from __future__ import annotations

import numpy as np
import pytest

from antisway.config import load_config
from model import POS, VEL, PlantParams, SettingsError
from sim import SimSettings, Simulator

DT = 0.005
WEIGHT = (2.0 + 0.2) * 9.81


def test_a_run_away_command_ends_in_a_travel_limit_fault_at_the_stop():
    settings = SimSettings(travel_min=(-0.3, -0.3, -0.3), travel_max=(0.3, 0.3, 0.3))
    sim = Simulator(PlantParams(configuration="hanging"), settings, DT)
    for _ in range(2000):  # 60 N for 10 s would carry it tens of metres
        sim.step([60.0, 0.0, WEIGHT])
        if sim.fault is not None:
            break
    assert sim.fault is not None and sim.fault.kind == "travel_limit"
    assert "x end stop" in sim.fault.reason and "0.3" in sim.fault.reason
    stopped = sim.state
    assert stopped[0] == pytest.approx(0.3) and np.all(stopped[VEL] == 0.0)
    for _ in range(100):  # frozen at the stop, time goes on
        sim.step([60.0, 0.0, WEIGHT])
    assert np.array_equal(sim.state, stopped) and sim.fault.kind == "travel_limit"


def test_a_bare_simulator_has_no_end_stops():
    sim = Simulator(PlantParams(configuration="hanging"), SimSettings(), DT)
    for _ in range(400):
        sim.step([8.0, 0.0, WEIGHT])
    assert sim.fault is None and sim.state[POS][0] > 2.0


def test_the_default_stops_are_a_margin_beyond_the_controllers_workspace():
    cfg = load_config(overrides=["controller.limits.workspace_max=[2,1,1]"])
    low, high = cfg.sim_travel
    assert high == (2.25, 1.25, 1.25) and low == (-1.25, -1.25, -0.75)
    own = load_config(overrides=["sim.travel_max=[0.5,0.5,0.5]"]).sim_travel
    assert own[1] == (0.5, 0.5, 0.5) and own[0] == low


def test_end_stops_are_validated():
    with pytest.raises(SettingsError, match=r"travel_min = .*: must be below travel_max .*\(y: "):
        SimSettings(travel_min=(0, 1, 0), travel_max=(1, 1, 1))
    outside = SimSettings(travel_max=(0.1, 1, 1), initial_state=(0.2,) + (0.0,) * 9)
    with pytest.raises(ValueError, match="outside the travel"):
        Simulator(PlantParams(), outside, DT)
