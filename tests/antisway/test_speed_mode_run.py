"""Speed-mode drives through the real nodes for the fixed-rope configurations (the
hoisting crane's are in test_hoist_run.py): ``cmd`` carries speed setpoints, the sim's
drives follow them through their own speed loop, in lockstep over a real Zenoh bus."""

from __future__ import annotations

import json

import pytest
import yaml

from antisway.config import load_config
from antisway.recording import read_recording
from tests.helpers import ROOT
from tests.helpers.runs import SCENARIOS, diagnosis, no_processes_left

#: Speed-mode drives; the limits then bound the setpoints, m/s (tests/controller/
#: test_speed_mode.py's).
SPEED_MODE = [
    "controller.drive.mode=speed",
    "sim.actuator.mode=speed",
    "controller.limits.force_min=[-2, -2, -1]",
    "controller.limits.force_max=[2, 2, 1]",
]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("config", "name", "settle_s"),
    [
        ("hanging.yaml", "crane_pick_and_place", None),
        # in speed mode the pole's plan is smoothed for the speed loop's lag: the single
        # move's reference takes 2.0 s where the force mode's takes 1.3 s
        ("default.yaml", "single_move", 2.5),
    ],
)
def test_a_fixed_rope_scenario_passes_with_speed_mode_drives(
    config, name, settle_s, tmp_path, write_config, spawn
):
    data = yaml.safe_load((ROOT / "config" / config).read_text(encoding="utf-8"))
    del data["bus"]
    cfg_path = write_config(config, **data)
    scenario = yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text(encoding="utf-8"))
    scenario.pop("config", None)  # its config's path is relative to it: given here instead
    if settle_s is not None:
        scenario["pass"]["settle_time_s"] = settle_s
    scenario_path = tmp_path / f"{name}.yaml"
    scenario_path.write_text(yaml.safe_dump(scenario, sort_keys=False), encoding="utf-8")
    out = tmp_path / "run"
    args = ["run", "--config", cfg_path, "--scenario", scenario_path, "--lockstep", "--out", out]
    run = spawn([*args, *(a for o in SPEED_MODE for a in ("--set", o)), "--no-plots"])
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    assert f"scenario {name} (lockstep): PASSED" in run.output()
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["passed"] is True and metrics["fault"] is None and metrics["fell"] is False
    assert load_config(out / "config.yaml").sim.actuator.mode == "speed"
    # the commands were speed setpoints, said so in each message, and moved the rig
    assert metrics["max_force_n"] is None and max(metrics["max_speed_setpoint_m_s"]) > 0.1
    commands = [m for _, m in read_recording(out / "recording.mcap").messages["cmd"]]
    assert commands and all(c.mode == "speed" for c in commands)
    no_processes_left(str(out))
