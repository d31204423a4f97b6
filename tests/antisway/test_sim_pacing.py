"""The realtime sim's pacing: an absolute schedule, and its own jitter in ``status``."""

from __future__ import annotations

import numpy as np
import pytest

from antisway.messages import SimStatus, State
from tests.helpers.live import Collector, wait_until


@pytest.mark.slow
@pytest.mark.alone  # it judges the sim's pacing on the wall clock
def test_the_realtime_sim_keeps_an_absolute_schedule_and_reports_its_jitter(
    spawn, write_config, tool_session, bus_keys
):
    path = write_config(sim={"rate_hz": 200.0, "status_hz": 10.0})
    sim = spawn(["sim", "--config", path])
    sim.wait_for_output("listening on")
    states = Collector(tool_session, bus_keys.state, State)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    states.wait_for(lambda s: True, 10.0, "the first state")

    def status_after(t: float) -> SimStatus:
        return wait_until(
            lambda: next(
                (s for s in statuses.snapshot() if s.t > t and s.jitter_us is not None), None
            ),
            30.0,
            f"a status after sim time {t:.2f} s",
        )

    s1 = status_after(states.snapshot()[-1].t + 0.4)
    s2 = status_after(s1.t + 3.0)
    status = s2
    wait_until(lambda: states.snapshot()[-1].t > s2.t, 5.0, "the states up to the status")
    got = np.array([s.t for s in states.snapshot()])
    arrival = np.array(states.arrival[: len(got)])

    def offset(t: float) -> float:
        """wall − sim time over the 0.3 s of states before ``t``; the minimum filters
        out the deliveries that a busy machine held up."""
        near = (got > t - 0.3) & (got <= t)
        return float(np.min(arrival[near] - got[near]))

    # Sim time keeps up with the wall clock: the sleeps' overshoots do not add up (with
    # sleep(dt) they would: ~0.1 ms per 5 ms step here). A step more than a period late
    # re-anchors the schedule; the status says how much time that gave up.
    lag = offset(s2.t) - offset(s1.t) - (s2.overrun_s - s1.overrun_s)
    assert abs(lag) <= 0.05 + 0.01 * (s2.t - s1.t), (lag, s1, s2)
    assert status.mode == "realtime" and status.jitter_us.median >= 0
    assert status.jitter_us.p99 >= status.jitter_us.median
    assert sim.stop() == 0
