"""``antisway run --config config/crane_hoist.yaml`` end to end: the real sim and controller
processes over a real Zenoh bus, each hoisting scenario in lockstep, judged on the truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from antisway.config import load_config
from antisway.messages import ControllerStatus
from antisway.recording import read_recording
from antisway.rig import rig_of
from antisway.scenario import load_scenario
from tests.helpers import ROOT
from tests.helpers.runs import SCENARIOS, diagnosis, no_processes_left

HOIST = ROOT / "config" / "crane_hoist.yaml"
#: Force mode instead of the shipped speed mode: the forces of
#: tests/controller/test_hoist_closed_loop.py, the sim's drives rated above them.
FORCE_MODE = [
    "controller.drive.mode=force",
    "sim.actuator.mode=force",
    "controller.limits.force_min=[-60, -60, -40]",
    "controller.limits.force_max=[60, 60, 20]",
    "sim.actuator.force_min=[-80, -80, -60]",
]


@pytest.fixture
def hoist_config(write_config) -> Path:
    """config/crane_hoist.yaml on the test's own rig and endpoint."""
    data = yaml.safe_load(HOIST.read_text(encoding="utf-8"))
    del data["bus"]
    return write_config("crane_hoist.yaml", **data)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "rope", "drive", "plots"),
    [
        ("hoist_lift_travel", (0.8, 2.0), "speed", True),  # 2 m of rope to 0.8 m
        ("hoist_lower_travel", (2.0, 2.8), "speed", False),
        ("hoist_obstacle", (1.2, 2.0), "force", False),  # up 0.8 m, across, down again
    ],
)
def test_each_hoisting_scenario_passes_and_reports_the_rope(
    name, rope, drive, plots, tmp_path, hoist_config, spawn
):
    out = tmp_path / "run"
    scenario = SCENARIOS / f"{name}.yaml"
    args = ["run", "--config", hoist_config, "--scenario", scenario, "--lockstep", "--out", out]
    overrides = [a for o in FORCE_MODE for a in ("--set", o)] if drive == "force" else []
    run = spawn([*args, *overrides, *([] if plots else ["--no-plots"])])
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    assert f"scenario {name} (lockstep): PASSED" in run.output()
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["passed"] is True and metrics["failed"] == [] and metrics["fault"] is None
    assert metrics["rope_length_m"]["min"] == pytest.approx(rope[0], abs=0.01)
    assert metrics["rope_length_m"]["max"] == pytest.approx(rope[1], abs=0.01)
    assert "rope_length_m min/max" in run.output()

    cfg = load_config(out / "config.yaml")
    assert cfg.controller.drive.mode == cfg.sim.actuator.mode == drive
    # the commands' peaks in their own unit: speed setpoints, m/s, or forces, N
    peaks, other = ("max_speed_setpoint_m_s", "max_force_n")[:: 1 if drive == "speed" else -1]
    assert metrics[other] is None and len(metrics[peaks]) == 3
    assert np.all(np.asarray(metrics[peaks]) <= np.abs(cfg.controller.limits.force_max) + 1e-9)
    assert np.asarray(metrics[peaks]).max() > (0.1 if drive == "speed" else 1.0)
    assert metrics["force_limit_violations"] == 0
    rec = read_recording(out / "recording.mcap")
    targets = [t.position for t in load_scenario(scenario).targets]
    last = targets[-1]
    # the targets went out, and the controller's status came back, in the target frame:
    # each status names the rest at the start or a scenario target (its 5 Hz of wall time
    # may end before the last move's: a lockstep move can take less than a period)
    assert [m.position for _, m in rec.messages["target"]][-1] == last
    statuses = [m for _, m in rec.messages["status"] if isinstance(m, ControllerStatus)]
    reported = [m.target for m in statuses if m.steps > 0]  # once it has a state

    def named(target, among) -> bool:
        return any(np.allclose(target, t, atol=1e-9) for t in among)

    assert any(named(r, targets) for r in reported)  # a move's target, not only the rest
    assert all(named(r, [(0.0, 0.0, 0.0), *targets]) for r in reported), reported
    # the truth's load ends at the target, measured from its rest at the start, on the
    # rope that position takes (2 m less the lift)
    rig = rig_of(cfg.truth)
    final = np.array(rec.messages["truth"][-1][1].x)
    assert np.allclose(rig.from_controller(rig.load(final)), last, atol=0.01)
    assert final[2] == pytest.approx(cfg.plant.rope_length - last[2], abs=0.01)
    if plots:
        assert (out / "rope_length.png").stat().st_size > 10_000
    no_processes_left(str(out))
