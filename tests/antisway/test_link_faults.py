"""Link faults on purpose (``sim.link``): a tenth of the commands dropped.

A dropped command leaves its period to the newest command taken, which planned a force
for it (``Command.ahead``): the sim plays that one instead of the dropped answer's. At
10 % drops, runs of k drops come with probability 0.1^k per step: over a run's 600–1000
steps about 60–100 single gaps, 6–10 double and one triple, each filled by a force the
MPC planned one to three periods before, against the 0.21 s time constant of the sway
mode.

In lockstep the drops are the only gaps: the whole single move meets the scenario's
criteria, the same on any machine (the drops are seeded). In realtime the machine adds
its own late commands: on CI's loaded host (loop latency median 4.4 ms, p99 31 ms at the
5 ms period) 40 % of the periods. Before the commands carried their plan the sim held
the last force over each gap, and that run missed the criteria (0.11°, settled at
1.83 s); with it, runs here with 230 of 600 periods late settle at 1.28 s with at most
0.022° left, against the criteria's 1.5 s and 0.1°.
"""

from __future__ import annotations

import json

import pytest

from antisway.recording import read_recording
from tests.helpers.runs import (
    REALTIME_ENV,
    SCENARIOS,
    diagnosis,
    no_processes_left,
    shortened,
)

pytestmark = pytest.mark.slow


def drop_share(out) -> float:
    """The share of the accepted commands the sim's link dropped, from its last status."""
    statuses = [m for _, m in read_recording(out / "recording.mcap").messages["status"]]
    sim = [s for s in statuses if s.node == "sim"][-1]
    assert sim.link_drop == 0.1
    return sim.commands_dropped / (sim.commands_dropped + sim.commands_received)


def test_the_single_move_passes_in_lockstep_with_a_tenth_of_the_commands_dropped(
    tmp_path, write_config, spawn
):
    out = tmp_path / "run"
    config = write_config(sim={"link": {"drop": 0.1}})
    scenario = SCENARIOS / "single_move.yaml"
    args = ["run", "--config", config, "--scenario", scenario, "--lockstep"]
    run = spawn([*args, "--out", out, "--no-plots"])
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["mode"] == "lockstep"
    assert metrics["passed"] is True, metrics["failed"]
    share = drop_share(out)
    assert 0.06 < share < 0.14, share  # 10 % of about 1000 commands (binomial sd ≈ 1 %)
    no_processes_left(str(out))


@pytest.mark.alone
def test_the_single_move_passes_in_realtime_with_a_tenth_of_the_commands_dropped(
    tmp_path, write_config, spawn
):
    out = tmp_path / "run"
    config = write_config(sim={"link": {"drop": 0.1}, "status_hz": 10.0})
    scenario = shortened("single_move", 3.0, tmp_path)
    args = ["run", "--config", config, "--scenario", scenario, "--realtime"]
    run = spawn([*args, "--out", out, "--no-plots"], env=REALTIME_ENV)
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["mode"] == "realtime" and metrics["passed"] is True, metrics["failed"]
    share = drop_share(out)
    assert 0.06 < share < 0.14, share  # 10 % of about 600 commands (binomial sd ≈ 1.2 %)
    no_processes_left(str(out))
