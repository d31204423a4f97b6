"""Scenario files: validation with key paths, and the effective config they make."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from antisway.config import Config, ConfigError, load_config
from antisway.scenario import LOCKSTEP_TIMEOUT_S, effective_config, load_scenario
from model import POS, SWAY, SWAY_RATE, VEL

REPO = Path(__file__).resolve().parents[2]
SHIPPED = sorted((REPO / "config" / "scenarios").glob("*.yaml"))

GOOD = {
    "name": "t",
    "duration_s": 2.0,
    "targets": [{"t": 0.1, "position": [0.2, 0.0, 0.0]}],
    "pass": {
        "max_sway_deg": 10.0,
        "residual_sway_deg": 0.5,
        "settle_time_s": 1.0,
        "position_tolerance_m": 0.01,
    },
}


def write(tmp_path: Path, data: dict, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def errors(path: Path, cfg: Config | None = None) -> str:
    with pytest.raises(ConfigError) as info:
        effective_config(load_scenario(path), cfg or Config(), (), None)
    return str(info.value)


def test_the_shipped_scenarios_are_valid_on_their_rigs():
    assert {p.stem for p in SHIPPED} >= {
        "single_move",
        "pick_and_place",
        "push",
        "retarget",
        "crane_pick_and_place",
    }
    for path in SHIPPED:
        s = load_scenario(path)
        assert s.name == path.stem
        cfg = effective_config(s, load_config(REPO / "config" / "default.yaml"), (), "lockstep")
        assert cfg.sim.mode == "lockstep"


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"duraton_s": 1.0}, "s.yaml: duraton_s: unknown key (did you mean 'duration_s'?)"),
        ({"targets": [{"t": 0.1, "positon": [0, 0, 0]}]}, "targets[0].positon: unknown key"),
        ({"targets": [{"t": 0.1, "position": [0, 0]}]}, "targets[0].position = [0, 0]: expected"),
        ({"duration_s": "long"}, 'duration_s = "long": expected a number'),
        ({"pass": {"max_sway_deg": 1}}, "pass.residual_sway_deg: missing required key"),
        ({"pass": {**GOOD["pass"], "settle_time_s": -1}}, "settle_time_s = -1.0: must be > 0"),
        ({"disturbances": [{"t": 1, "kind": "push"}]}, "disturbances[0].impulse = null: must be"),
        ({"disturbances": [{"t": 1, "kind": "gust", "force": [1, 0, 0]}]}, "disturbances[0].kind"),
        ({"name": "a b"}, 'name = "a b": must match'),
        ({"initial_tilt_deg": [95, 0]}, "initial_tilt_deg = [95.0, 0.0]: each angle must be in"),
        ({"config": "nowhere.yaml"}, "config = 'nowhere.yaml': no such file"),
    ],
)
def test_a_bad_scenario_names_the_key_and_the_file(tmp_path, change, expected):
    path = write(tmp_path, {**GOOD, **change})
    message = errors(path)
    assert str(path) in message
    assert expected in message


def test_missing_required_keys_are_named(tmp_path):
    message = errors(write(tmp_path, {"targets": []}))
    for key in ("name", "duration_s", "pass"):
        assert f"{key}: missing required key" in message


def test_targets_must_be_in_time_order_and_inside_the_run(tmp_path):
    targets = [
        {"t": 1.0, "position": [0.1, 0, 0]},
        {"t": 0.5, "position": [0.2, 0, 0]},
        {"t": 3.0, "position": [0.2, 0, 0]},
    ]
    message = errors(write(tmp_path, {**GOOD, "targets": targets}))
    assert "targets[1].t = 0.5: not after targets[0].t = 1.0" in message
    assert "targets[2].t = 3.0: after the end, duration_s = 2.0" in message


def test_a_target_outside_the_workspace_is_refused_with_the_config_bound(tmp_path):
    targets = [{"t": 0.1, "position": [2.0, 0.0, 0.0]}]
    message = errors(write(tmp_path, {**GOOD, "targets": targets}))
    assert "targets[0].position = [2.0, 0.0, 0.0]: outside the controller's workspace" in message
    assert "x = 2 not in [-1.0, 1.0]" in message
    # The workspace is the effective config's: widen it and the same target is fine.
    cfg = load_config(None, ["controller.limits.workspace_max=[3, 1, 1]"])
    effective_config(load_scenario(tmp_path / "s.yaml"), cfg, (), None)


def test_disturbances_and_the_initial_tilt_reach_the_sim_config(tmp_path):
    data = {
        **GOOD,
        "initial_tilt_deg": [0.0, 5.0],
        "disturbances": [
            {"t": 0.5, "kind": "push", "impulse": [0.1, 0.0, 0.0]},
            {"t": 1.0, "kind": "wind", "force": [0.5, 0.0, 0.0], "gust_std": 0.1},
        ],
    }
    cfg = effective_config(load_scenario(write(tmp_path, data)), Config(), (), "lockstep")
    assert [(i.t, i.impulse) for i in cfg.sim.impulses] == [(0.5, (0.1, 0.0, 0.0))]
    assert cfg.sim.wind.force == (0.5, 0.0, 0.0)
    assert cfg.sim.wind.start_s == 1.0
    assert cfg.sim.wind.gust_std == 0.1
    x0 = np.array(cfg.sim.initial_state)
    l = cfg.plant.l  # noqa: E741
    # A right-handed rotation about y tips the upright pole towards +x by 5°.
    assert x0[SWAY][0] == pytest.approx(l * math.sin(math.radians(5.0)))
    assert x0[SWAY][1] == pytest.approx(0.0, abs=1e-15)
    assert np.all(x0[POS] == 0.0) and np.all(x0[VEL] == 0.0) and np.all(x0[SWAY_RATE] == 0.0)
    # Lockstep raises the wall-clock timeouts so a slow machine cannot change the run.
    assert cfg.sim.command_timeout_s == LOCKSTEP_TIMEOUT_S
    assert cfg.controller.state_timeout_s == LOCKSTEP_TIMEOUT_S


def test_a_tilt_about_x_on_a_hanging_pole(tmp_path):
    data = {**GOOD, "targets": [], "initial_tilt_deg": [10.0, 0.0], "config": {"plant": {}}}
    data["config"] = {"plant": {"configuration": "hanging"}}
    cfg = effective_config(load_scenario(write(tmp_path, data)), Config(), (), None)
    # The hanging pole points down: rotating it about +x swings the sphere towards +y.
    assert cfg.sim.initial_state[SWAY][1] == pytest.approx(cfg.plant.l * math.sin(math.radians(10)))


def test_a_tilt_beyond_the_fault_angle_is_refused(tmp_path):
    message = errors(write(tmp_path, {**GOOD, "initial_tilt_deg": [0.0, 70.0]}))
    assert "initial_tilt_deg: not a valid start" in message


def test_a_config_file_replaces_the_rig_but_keeps_the_bus():
    s = load_scenario(REPO / "config" / "scenarios" / "crane_pick_and_place.yaml")
    cfg = load_config(None, ["bus.rig=mine", "controller.weights.sway=123"])
    eff = effective_config(s, cfg, ("controller.weights.sway=123",), None)
    crane = load_config(REPO / "config" / "hanging.yaml")
    assert eff.plant == crane.plant
    assert eff.controller.dt == crane.controller.dt
    assert eff.bus.rig == "mine"
    assert eff.controller.weights.sway == 123.0  # --set wins over the scenario's file


def test_config_overrides_merge_and_set_wins(tmp_path):
    data = {**GOOD, "config": {"controller": {"horizon": 20, "weights": {"sway": 50.0}}}}
    s = load_scenario(write(tmp_path, data))
    eff = effective_config(s, Config(), ("controller.horizon=30",), None)
    assert eff.controller.weights.sway == 50.0
    assert eff.controller.horizon == 30
    bad = load_scenario(write(tmp_path, {**GOOD, "config": {"controller": {"horizon": 0}}}))
    with pytest.raises(ConfigError, match=r"s\.yaml: config: controller\.horizon = 0"):
        effective_config(bad, Config(), (), None)
