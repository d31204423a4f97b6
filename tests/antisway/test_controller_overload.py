"""The controller node against a test session playing the sim: overload, the delay it reports."""

from __future__ import annotations

import contextlib
import json
import time

import numpy as np
import pytest

from antisway import bus
from antisway.messages import Command, Event, State, Status
from tests.helpers.live import Collector, wait_until


@contextlib.contextmanager
def played_sim(spawn, write_config, bus_settings, *args: str):
    """A controller node (``args`` on its command line, its status at 20 Hz), up, and
    the test's own session, which plays the sim: yields (session, the node's process)."""
    path = write_config(controller={"telemetry": {"status_hz": 20.0}})
    session = bus.open_session(bus_settings, listen=True)
    try:
        controller = spawn(["controller", "--config", path, *args])
        controller.wait_for_output("antisway controller: rig")
        yield session, controller
    finally:
        session.close()


@pytest.mark.slow
def test_under_overload_the_newest_state_is_answered_and_the_stale_ones_counted(
    spawn, write_config, bus_settings, bus_keys
):
    """States at twice the rate the node answers them: latency stays bounded."""
    with played_sim(spawn, write_config, bus_settings) as (session, _):
        cmds = Collector(session, bus_keys.cmd, Command)
        statuses = Collector(session, bus_keys.status, Status)
        pub = bus.declare_publisher(session, bus_keys.state, "state")
        sent: dict[int, float] = {}

        def put(k: int) -> None:
            sent[k] = time.perf_counter()
            bus.publish(pub, State.perfect(seq=k, t=k * 0.005, x=[0.0] * 10))

        k = 0
        give_up = time.monotonic() + 30.0
        while not cmds.snapshot():  # until the route is up
            assert time.monotonic() < give_up, "no command within 30 s"
            k += 1
            put(k)
            time.sleep(0.01)
        unrouted = k  # states that may have found no subscriber yet
        for _ in range(200):  # warm-up, one state at a time
            k += 1
            n = len(cmds.snapshot())
            put(k)
            wait_until(lambda n=n: len(cmds.snapshot()) > n, 5.0, "an answer")
        # The node's own time per state (arrival → command put), measured one state at a
        # time (the cold path). In a flood the path stays hot and is about twice as fast
        # (bench/README.md's profile), so the flood comes at four times the cold rate:
        # about twice what the node can answer, on a busy machine or an idle one.
        busy = wait_until(
            lambda: next(
                (
                    s.step_time_us
                    for s in reversed(statuses.snapshot())
                    if s.node == "controller" and s.step_time_us
                ),
                None,
            ),
            5.0,
            "a status with step times",
        )
        service = busy.median * 1e-6
        period = service / 4
        first = k + 1
        deadline = time.perf_counter()
        for _ in range(2000):
            k += 1
            deadline += period
            while time.perf_counter() < deadline:
                pass
            put(k)
        last = k
        wait_until(
            lambda: any(c.seq == last for c in cmds.snapshot()), 5.0, "the last state's answer"
        )
        flood = [
            (c, a) for c, a in zip(cmds.snapshot(), cmds.arrival, strict=False) if c.seq >= first
        ]
        assert len(flood) < 2000 * 0.9, f"{len(flood)} of 2000 answered at twice the rate"
        latency = np.array([a - sent[c.seq] for c, a in flood])
        # Bounded: a node answering every state in order would answer the last one
        # (2000 − 500) × service after it was sent (the flood lasts 500 service times);
        # skipping to the newest, the last answer comes within a third of that (what is
        # left is Zenoh's and Python's own queueing of 2000 samples, not the steps: on an
        # idle machine well within a fifth, with two busy processes beside the suite
        # 1/4.3 of it once, 293 ms).
        fifo_last = (2000 - 2000 * period / service) * service
        bound = max(fifo_last / 3, 0.02)
        assert latency[-1] < bound and np.percentile(latency, 99) < 2.5 * bound, (
            f"last {latency[-1] * 1e3:.1f} ms, p99 {np.percentile(latency, 99) * 1e3:.1f} ms, "
            f"service {1e3 * service:.2f} ms"
        )
        status = wait_until(
            lambda: next(
                (
                    s
                    for s in reversed(statuses.snapshot())
                    if s.node == "controller" and s.steps + s.skipped_states >= last - unrouted
                ),
                None,
            ),
            5.0,
            "a status counting every state",
        )
        assert status.skipped_states >= 2000 - len(flood) - 5  # the flood's unanswered
        assert status.steps + status.skipped_states <= last  # answered or counted, each once


@pytest.mark.slow
def test_auto_delay_compensation_follows_the_delay_the_sim_reports(
    spawn, write_config, bus_settings, bus_keys
):
    with played_sim(spawn, write_config, bus_settings, "--delay-steps", "auto") as (
        session,
        controller,
    ):
        assert "delay compensation auto" in controller.output()
        statuses = Collector(session, bus_keys.status, Status)
        events = Collector(session, bus_keys.events, Event)
        pub = session.declare_publisher(bus_keys.status)
        # The sim's status as the link-fault options report it (parsed loosely: only
        # ``node`` and ``link_delay_s`` matter).
        sim_status = {"v": 1, "seq": 0, "t": 0.0, "node": "sim", "link_delay_s": 0.02}

        def compensating(steps: int) -> bool:
            pub.put(json.dumps(sim_status))
            return any(
                s.node == "controller" and s.delay_steps == steps for s in statuses.snapshot()
            )

        wait_until(lambda: compensating(4), 20.0, "4 periods (20 ms at 5 ms) compensated")
        applied = events.wait_for(lambda e: e.kind == "config_applied", 5.0, "the event")
        assert "delay compensation: 4 control periods" in applied.reason
        assert "sim.link.delay_s = 0.02 s" in applied.reason


@pytest.mark.slow
def test_the_link_delay_of_a_realtime_sims_round_trips_is_compensated_never_a_lockstep_ones(
    spawn, write_config, bus_settings, bus_keys
):
    with played_sim(spawn, write_config, bus_settings) as (session, _):
        statuses = Collector(session, bus_keys.status, Status)
        pub = session.declare_publisher(bus_keys.status)

        def sim_status(mode: str, round_trip_us: float) -> str:
            return json.dumps(
                {"v": 1, "seq": 0, "t": 0.0, "node": "sim", "mode": mode,
                 "round_trips_us": [round_trip_us] * 40}
            )  # fmt: skip

        # a lockstep sim waits for each answer: its round trips (60 ms: 12 periods) are
        # no link's delay; a realtime one's 24 ms are: 4 periods at 5 ms
        for _ in range(5):
            pub.put(sim_status("lockstep", 60e3))

        def compensated() -> list[int]:
            pub.put(sim_status("realtime", 24e3))
            return [s.delay_steps for s in statuses.snapshot() if s.node == "controller"]

        wait_until(lambda: 4 in compensated(), 20.0, "4 periods compensated")
        assert max(compensated()) == 4  # the lockstep round trips were never taken
