"""Link faults on purpose (``sim.link``): the single move in realtime with a tenth of
the commands dropped still meets the scenario's own pass criteria (played for 3 s: the
move settles by 1.3 s, and the residual sway is read over the last second).

Why the scenario's bounds need no relaxation: a dropped command makes the sim hold the
previous force one more 5 ms period (zero-order hold, as for a late one). At 10 % drops,
runs of k drops come with probability 0.1^k per step: over the 600 steps of the run
about 60 single holds, 6 double and 0.6 triple are expected, i.e. force updates 10–15 ms
late at worst, against the 0.21 s time constant of the sway mode. The MPC's force-rate
cost keeps consecutive forces within a few newtons, so a held force is a small, short
error that the next command corrects; the sway bound (16°) has 4.5° of margin over the
reference's own 11.5°.
"""

from __future__ import annotations

import json

import pytest

from antisway.recording import read_recording
from tests.helpers.runs import REALTIME_ENV, diagnosis, no_processes_left, shortened

pytestmark = pytest.mark.slow


@pytest.mark.alone
def test_the_single_move_passes_in_realtime_with_a_tenth_of_the_commands_dropped(
    tmp_path, write_config, spawn
):
    out = tmp_path / "run"
    config = write_config(sim={"link": {"drop": 0.1}, "status_hz": 10.0})
    run = spawn(
        [
            "run",
            "--config",
            config,
            "--scenario",
            shortened("single_move", 3.0, tmp_path),
            "--realtime",
            "--out",
            out,
            "--no-plots",
        ],
        env=REALTIME_ENV,
    )
    assert run.popen.wait(150) == 0, diagnosis(run, out)
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["passed"] is True, metrics["failed"]

    statuses = [m for _, m in read_recording(out / "recording.mcap").messages["status"]]
    sim = [s for s in statuses if s.node == "sim"][-1]
    assert sim.link_drop == 0.1
    share = sim.commands_dropped / (sim.commands_dropped + sim.commands_received)
    assert 0.06 < share < 0.14, share  # 10 % of about 600 commands (binomial sd ≈ 1.2 %)
    no_processes_left(str(out))
