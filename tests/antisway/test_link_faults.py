"""Link faults on purpose (``sim.link``): a tenth of the commands dropped.

In lockstep the whole single move meets the scenario's own pass criteria. A dropped
command makes the sim hold the previous force one more 5 ms period (zero-order hold, as
for a late one). At 10 % drops, runs of k drops come with probability 0.1^k per step:
over the 1000 steps of the run about 100 single holds, 10 double and 1 triple are
expected, i.e. force updates 10–15 ms late at worst, against the 0.21 s time constant of
the sway mode. The MPC's force-rate cost keeps consecutive forces within a few newtons,
so a held force is a small, short error that the next command corrects. Lockstep, so
that the drops are the only holds: the run is the same on any machine (the drops are
seeded).

In realtime the drops come on top of the commands the machine itself makes late: on a
loaded host (the CI's: loop latency median 4.4 ms, p99 31 ms at the 5 ms period, 246
late of 600) they were 40 % of the periods, and the residual sway the criteria bound
depends on how many (0.02–0.17° in runs here, with 23–246 late). So the realtime run is
held to what the drops must never cost: the pole does not fall, the end-effector
arrives, no process is left, and the sim drops its share.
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
def test_the_single_move_arrives_in_realtime_with_a_tenth_of_the_commands_dropped(
    tmp_path, write_config, spawn
):
    out = tmp_path / "run"
    config = write_config(sim={"link": {"drop": 0.1}, "status_hz": 10.0})
    scenario = shortened("single_move", 3.0, tmp_path)
    args = ["run", "--config", config, "--scenario", scenario, "--realtime"]
    run = spawn([*args, "--out", out, "--no-plots"], env=REALTIME_ENV)
    assert run.popen.wait(150) in (0, 1), diagnosis(run, out)  # 1: a criterion missed
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["mode"] == "realtime" and metrics["fault"] is None
    assert metrics["fell"] is False, diagnosis(run, out)
    assert metrics["final_position_error_m"] < 0.01, diagnosis(run, out)
    assert metrics["force_limit_violations"] == 0
    share = drop_share(out)
    assert 0.06 < share < 0.14, share  # 10 % of about 600 commands (binomial sd ≈ 1.2 %)
    no_processes_left(str(out))
