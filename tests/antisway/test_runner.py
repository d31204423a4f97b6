"""``antisway run`` end to end: real sim and controller processes on a real Zenoh bus."""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
from pathlib import Path

import pytest
import yaml

from antisway.bus import free_port
from antisway.config import load_config
from antisway.recording import read_recording
from antisway.scenario import load_scenario
from tests.helpers import ROOT
from tests.helpers.live import ANTISWAY, wait_until
from tests.helpers.runs import (
    REALTIME_ENV,
    SCENARIOS,
    diagnosis,
    no_processes_left,
    processes_mentioning,
    shortened,
)

PLOTS = ("position", "sway", "forces", "timing", "disturbance", "path_xy")


def check_lockstep_run(out: Path, name: str, output: str, plots: bool) -> None:
    """A lockstep run of shipped scenario ``name`` in ``out`` passed, recorded every
    state, wrote its metrics, its plots if ``plots`` (else none) and its logs, and left
    no process behind."""
    assert f"scenario {name} (lockstep): PASSED" in output
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["passed"] is True and metrics["failed"] == []
    assert metrics["fell"] is False and metrics["mode"] == "lockstep"
    cfg = load_config(out / "config.yaml")
    assert cfg.sim.mode == "lockstep"
    duration = load_scenario(SCENARIOS / f"{name}.yaml").duration_s
    assert metrics["steps"] == round(duration / cfg.sim_dt) + 1  # every state recorded
    assert metrics["laws"].get("mpc", 0) > 0.9 * metrics["steps"]
    assert metrics["loop_latency_us"]["median"] > 0
    # the sim measured the round trips: one per command it took (all of them in lockstep)
    assert metrics["loop_latency_source"] == "sim"
    for key in ("max_sway_deg", "residual_sway_deg", "settle_time_s", "tracking_rmse_m"):
        assert isinstance(metrics[key], float), key
    if plots:
        for plot in PLOTS:
            assert (out / f"{plot}.png").stat().st_size > 10_000
    else:
        assert not list(out.glob("*.png"))
    assert (out / "sim.log").read_text(encoding="utf-8").startswith("antisway sim:")
    no_processes_left(str(out))


@pytest.mark.slow
@pytest.mark.parametrize(
    # single_move is the demo's: test_run_with_no_arguments_is_the_demo runs it; the
    # hoisting crane's, on its own config: tests/antisway/test_hoist_run.py runs each
    "name",
    sorted(
        p.stem
        for p in SCENARIOS.glob("*.yaml")
        if p.stem != "single_move" and not p.stem.startswith("hoist_")
    ),
)
def test_every_shipped_scenario_passes_in_lockstep(name, tmp_path, write_config, spawn):
    """On the shipped config a user runs it with: the scenario's own, else
    config/default.yaml (the push scenario, passing on the built-in defaults, failed there
    unnoticed once the default rig had its pivot encoder)."""
    out = tmp_path / "run"
    scenario = SCENARIOS / f"{name}.yaml"
    default = yaml.safe_load((ROOT / "config" / "default.yaml").read_text(encoding="utf-8"))
    del default["bus"]
    config = write_config("default.yaml", **default)
    args = ["run", "--config", config, "--scenario", scenario, "--lockstep"]
    run = spawn([*args, "--out", out, "--no-plots"])  # the demo's test checks the plots
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    assert f"report: {out}" in run.output()
    check_lockstep_run(out, name, run.output(), plots=False)


@pytest.mark.slow
@pytest.mark.alone
def test_the_single_move_passes_in_realtime(tmp_path, write_config, spawn):
    """The single move's targets and criteria, played for 3 s (it settles by 1.3 s)."""
    out = tmp_path / "run"
    scenario = shortened("single_move", 3.0, tmp_path)
    args = ["run", "--config", write_config(), "--scenario", scenario, "--realtime"]
    run = spawn([*args, "--out", out, "--no-plots"], env=REALTIME_ENV)
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["mode"] == "realtime"
    assert metrics["passed"] is True
    # Wall-clock paced: 3 s of sim time at 200 Hz (give or take a step at each end).
    assert abs(metrics["steps"] - 601) <= 2
    no_processes_left(str(out))


@pytest.mark.slow
def test_an_interrupted_run_stops_its_nodes_and_keeps_the_recording(tmp_path, write_config, spawn):
    out = tmp_path / "run"
    scenario = SCENARIOS / "single_move.yaml"
    run = spawn(
        ["run", "--config", write_config(), "--scenario", scenario, "--realtime", "--out", out]
    )
    run.wait_for_output("nodes up", timeout=90)
    wait_until(lambda: max(progress_times(run.output()), default=0) >= 1.0, 60, "t = 1 s")
    nodes = " ".join(processes_mentioning(str(out)))
    assert "sim --config" in nodes and "controller --config" in nodes
    assert run.stop(signal.SIGINT, timeout=30) == 130, run.output()
    assert "interrupted" in run.output()
    no_processes_left(str(out))
    states = read_recording(out / "recording.mcap").messages["state"]
    assert len(states) > 100
    assert not (out / "metrics.json").exists()


def progress_times(output: str) -> list[float]:
    """The scenario times of the progress lines (``t   1.23/5 s  sway ...``)."""
    return [float(t) for t in re.findall(r"^t +([0-9.]+)/", output, re.MULTILINE)]


def port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


@pytest.mark.slow
def test_run_with_no_arguments_is_the_demo(tmp_path):
    """make demo's job, no flags: config/default.yaml (rig demo on the default endpoint,
    so it waits for a demo running elsewhere to end), the single move, lockstep."""
    wait_until(lambda: port_free(7447), 120, "the default endpoint 127.0.0.1:7447 to be free")
    run = subprocess.run(
        [ANTISWAY, "run"], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stdout + run.stderr
    (out,) = (tmp_path / "runs").glob("*-single_move")
    assert f"report: {out.relative_to(tmp_path)}" in run.stdout
    check_lockstep_run(out, "single_move", run.stdout, plots=True)
    # Not a terminal: one progress line per second, no carriage returns; no library warning.
    assert "\r" not in run.stderr
    times = progress_times(run.stderr)
    assert times and times[-1] == 5.0 and times == sorted(times), run.stderr
    assert "warn" not in (run.stdout + run.stderr).lower()


@pytest.mark.slow
def test_run_with_view_serves_it_live(tmp_path, write_config, spawn):
    scenario = tmp_path / "hold.yaml"
    hold = {
        "name": "hold",
        "duration_s": 1.0,
        "targets": [],
        "pass": {
            "max_sway_deg": 1.0,
            "residual_sway_deg": 0.5,
            "settle_time_s": 1.0,
            "position_tolerance_m": 0.01,
        },
    }
    scenario.write_text(yaml.safe_dump(hold), encoding="utf-8")
    out, port = tmp_path / "run", free_port()
    args = ["run", "--config", write_config(), "--scenario", scenario, "--lockstep"]
    run = spawn([*args, "--view", str(port), "--out", out, "--no-plots"])
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    assert f"live on ws://127.0.0.1:{port}" in run.output()
    assert f"serving ws://127.0.0.1:{port}" in (out / "view.log").read_text(encoding="utf-8")
    no_processes_left(str(out))


def bad_run(tmp_path: Path, write_config, data: dict, *flags: str) -> subprocess.CompletedProcess:
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml.safe_dump(data), encoding="utf-8")
    out = tmp_path / "run"
    args = ["run", "--config", str(write_config()), "--scenario", str(scenario), "--out", str(out)]
    result = subprocess.run([ANTISWAY, *args, *flags], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert not out.exists()  # nothing started, nothing written
    assert not processes_mentioning(str(tmp_path))
    return result


GOOD = yaml.safe_load((SCENARIOS / "single_move.yaml").read_text(encoding="utf-8"))


def test_a_scenario_with_an_unknown_key_exits_2(tmp_path, write_config):
    result = bad_run(tmp_path, write_config, {**GOOD, "duraton": 3})
    assert result.stderr.strip() == f"{tmp_path / 'bad.yaml'}: duraton: unknown key" + (
        " (did you mean 'duration_s'?)"
    )


def test_a_target_outside_the_workspace_exits_2(tmp_path, write_config):
    targets = [{"t": 0.2, "position": [0.5, 0.0, 1.5]}]
    result = bad_run(tmp_path, write_config, {**GOOD, "targets": targets})
    assert "targets[0].position = [0.5, 0.0, 1.5]: outside the controller's workspace" in (
        result.stderr
    )
    assert "z = 1.5 not in [-0.5, 1.0]" in result.stderr


def test_targets_out_of_order_exit_2(tmp_path, write_config):
    targets = [{"t": 1.0, "position": [0.5, 0, 0]}, {"t": 0.5, "position": [0, 0, 0]}]
    result = bad_run(tmp_path, write_config, {**GOOD, "targets": targets})
    assert "targets[1].t = 0.5: not after targets[0].t = 1.0" in result.stderr


def test_realtime_refuses_a_scenario_that_needs_lockstep(tmp_path, write_config):
    data = yaml.safe_load((SCENARIOS / "push.yaml").read_text(encoding="utf-8"))
    result = bad_run(tmp_path, write_config, data, "--realtime")
    assert "disturbances: need lockstep (--lockstep)" in result.stderr
