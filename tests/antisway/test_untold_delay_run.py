"""``antisway run`` with two control periods of actuator delay that nobody told the
controller (``sim.actuator.delay_s``): real sim and controller processes over Zenoh, in
lockstep, judged on the truth.

The controller measures the whole delay from the response and compensates it; its commands
tag only the link's part (``Command.delay_steps``: the period the rig applies them from),
here none. When they tagged the whole delay, the rig held each command that much longer
before its drives' own dead time, so the delay the controller measured grew with what it
compensated: 2, 4, 6, 8 periods on the inverted pole, which missed its single move
(0.12° left, settled at 4.5 s); the hoisting crane swung 0.6° on.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from antisway.config import load_config
from antisway.recording import read_recording
from tests.helpers import ROOT
from tests.helpers.runs import SCENARIOS, diagnosis, no_processes_left

pytestmark = pytest.mark.slow


def _run(spawn, out: Path, config: Path, scenario: Path, overrides: list[str]):
    args = ["run", "--config", config, "--scenario", scenario, "--lockstep", "--no-plots"]
    # no wall-clock limit on OSQP: the outcome is the iterations', not the host's load
    overrides = [*overrides, "controller.solver.time_limit_fraction=null"]
    run = spawn([*args, *[a for o in overrides for a in ("--set", o)], "--out", out])
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["passed"] is True, metrics["failed"]
    rec = read_recording(out / "recording.mcap")
    tags = {m.delay_steps for _, m in rec.messages["cmd"]}
    # the delay compensated at the end, from the last estimate (sim-time decimated, so
    # there is one near the end; the status's 5 Hz of wall time may end sooner)
    last = rec.messages["estimate"][-1][1]
    dt = load_config(out / "config.yaml").controller.dt
    no_processes_left(str(out))
    return tags, round((last.acts_at - last.t) / dt)


def test_the_inverted_pole_measures_an_untold_actuator_delay_and_passes(
    tmp_path, write_config, spawn
):
    config = write_config(sim={"actuator": {"delay_s": 0.01}})  # two 5 ms periods
    scenario = SCENARIOS / "single_move.yaml"
    tags, compensated = _run(spawn, tmp_path / "run", config, scenario, [])
    assert compensated == 2
    assert tags == {0}  # lockstep: the link delays nothing


def test_the_hoisting_crane_with_its_camera_measures_an_untold_delay_and_passes(
    tmp_path, write_config, spawn
):
    data = yaml.safe_load((ROOT / "config" / "crane_hoist.yaml").read_text(encoding="utf-8"))
    del data["bus"]
    config = write_config("crane_hoist.yaml", **data)
    overrides = ["sim.actuator.delay_s=0.04", "sensors.preset=crane_camera"]  # 2 × 20 ms
    scenario = SCENARIOS / "hoist_lift_travel.yaml"
    tags, compensated = _run(spawn, tmp_path / "run", config, scenario, overrides)
    assert compensated == 2
    assert tags == {0}
