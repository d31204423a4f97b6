"""The sim node's command inbox in-process: the one-writer binding and the link faults."""

from __future__ import annotations

import time

import numpy as np

from antisway.messages import Command
from antisway.sim_inbox import CommandInbox
from sim.settings import LinkSettings


def cmd(seq: int, source: str, ux: float = 0.0) -> Command:
    return Command(seq=seq, t=0.0, u=(ux, 0.0, 21.0), law="mpc", source=source)


def inbox(lockstep: bool = False, link: LinkSettings | None = None) -> CommandInbox:
    return CommandInbox(lockstep, 20, link or LinkSettings(), dt=0.005, seed=3)


def test_the_oldest_live_token_holds_the_rig_and_hands_it_on():
    box = inbox()
    assert box.token("a", True) == (None, "a")
    assert box.token("b", True) == ("a", "a")  # a second controller does not take it
    box.published = 1
    assert box.offer(cmd(1, "b"))[0] == "foreign"
    assert box.offer(cmd(1, "a")) is None
    assert box.token("a", False) == ("a", "b")
    box.published = 2
    assert box.offer(cmd(2, "b")) is None
    assert box.token("b", False) == ("b", None)
    box.published = 3
    assert box.offer(cmd(3, "b"))[0] == "foreign"  # no token: nobody holds the rig


def test_each_foreign_source_is_reported_once_and_every_command_counted():
    box = inbox()
    box.token("ctl", True)
    reasons = []
    for k in range(10):
        box.published = k
        for source in ("", "evil", "ctl"):
            verdict = box.offer(cmd(k, source, ux=0.0 if source == "ctl" else 60.0))
            if verdict is not None:
                assert verdict[0] == "foreign"
                reasons.append(verdict[1])
    said = [r for r in reasons if r is not None]
    assert len(said) == 2 and "(no source)" in said[0] and "evil" in said[1]
    assert all("bound to controller ctl" in r and "no controller token" in r for r in said)
    assert box.foreign == 20 and box.received == 10
    assert box.take(1.0)[0] == 0.0  # the controller's force, never the 60 N


def test_a_seeded_share_of_commands_is_dropped_and_the_last_one_held():
    def run() -> list[int]:
        box = inbox(link=LinkSettings(drop=0.1))
        box.token("ctl", True)
        dropped = []
        for k in range(2000):
            box.published = k
            box.offer(cmd(k, "ctl", ux=float(k)))
            u = box.take(1.0)
            if u is not None and u[0] != k:
                dropped.append(k)
                assert u[0] < k  # held: the newest command that got through
        assert box.dropped == len(dropped) and box.received == 2000 - len(dropped)
        return dropped

    first = run()
    assert 150 < len(first) < 250  # 10 % of 2000, binomial sd 13
    assert run() == first  # seeded


def planned(seq: int, source: str, first: float, ahead: list[float], delay: int = 0) -> Command:
    """A command answering state ``seq`` whose forces' x is ``first``, then ``ahead``."""
    forces = [(ux, 0.0, 21.0) for ux in ahead]
    return Command(
        seq=seq, t=0.0, u=(first, 0.0, 21.0), law="mpc", source=source,
        delay_steps=delay, ahead=forces,
    )  # fmt: skip


def test_a_period_no_fresh_command_reaches_gets_the_newest_ones_planned_force():
    box = inbox()
    box.token("ctl", True)
    box.published = 10  # u is for state 10 + 2: the controller compensated 2 periods
    assert box.offer(planned(10, "ctl", 1.0, [2.0, 3.0], delay=2)) is None
    applied = []
    for k in range(10, 17):
        box.published = k  # no newer command arrives
        applied.append(box.take(1.0)[0])
    assert applied == [1.0, 1.0, 1.0, 2.0, 3.0, 3.0, 3.0]  # u up to its period, then held
    box.published = 17
    assert box.offer(planned(17, "ctl", 9.0, [])) is None
    assert box.take(1.0)[0] == 9.0  # a fresh one replaces the plan, and holds without one
    box.published = 18
    assert box.take(1.0)[0] == 9.0


def test_a_command_delivered_before_its_period_waits_for_it():
    box = inbox()
    box.token("ctl", True)
    box.published = 10
    assert box.offer(planned(10, "ctl", 1.0, [2.0, 3.0, 4.0, 5.0, 6.0])) is None
    assert box.take(1.0)[0] == 1.0
    box.published = 11  # compensating 3 periods: its force is for state 14
    assert box.offer(planned(11, "ctl", 20.0, [21.0], delay=3)) is None
    applied = []
    for k in range(11, 17):
        box.published = k
        applied.append(box.take(1.0)[0])
    assert applied == [2.0, 3.0, 4.0, 20.0, 21.0, 21.0]  # the older plan until 14
    box.published = 17  # a newer answer for an earlier period replaces a waiting one
    assert box.offer(planned(16, "ctl", 30.0, [], delay=4)) is None  # for state 20
    assert box.offer(planned(17, "ctl", 40.0, [], delay=1)) is None  # for state 18
    applied = []
    for k in (17, 18, 19, 20):
        box.published = k
        applied.append(box.take(1.0)[0])
    assert applied == [21.0, 40.0, 40.0, 40.0]


def test_a_dropped_answer_in_lockstep_plays_the_last_ones_plan():
    box = inbox(lockstep=True, link=LinkSettings(drop=0.5))
    box.token("ctl", True)
    applied, dropped = [], 0
    for k in range(40):
        box.published = k
        before = box.dropped
        box.offer(planned(k, "ctl", 10.0 * k, [10.0 * k + 1, 10.0 * k + 2, 10.0 * k + 3]))
        u = box.take(1.0)
        if box.dropped > before and k:
            dropped += 1
        applied.append(None if u is None else u[0])
    taken = [a for a in applied if a is not None]
    assert dropped > 5
    # period k gets its own answer's force 10 k or, when that was dropped, the newest
    # taken answer j's plan for it: 10 j + (k − j) (the last planned one past three)
    for k, a in enumerate(applied):
        if a is not None:
            j = int(a // 10)
            assert j <= k and a == 10 * j + min(k - j, 3), (k, a)
    assert len(taken) >= 35


def test_a_lockstep_delay_plays_the_delayed_commands_plan_for_the_period():
    box = inbox(lockstep=True, link=LinkSettings(delay_s=0.010))  # 2 steps at 5 ms
    box.token("ctl", True)
    applied = []
    for k in range(5):
        box.published = k
        assert box.offer(planned(k, "ctl", 10.0 * k, [10.0 * k + 1, 10.0 * k + 2])) is None
        u = box.take(1.0)
        applied.append(None if u is None else u[0])
    assert applied == [None, None, 2.0, 12.0, 22.0]  # answer k − 2's force planned for k


def test_lockstep_delay_is_whole_steps_holding_the_safe_action_first():
    box = inbox(lockstep=True, link=LinkSettings(delay_s=0.012))  # 2.4 → 2 steps at 5 ms
    box.token("ctl", True)
    applied = []
    for k in range(6):
        box.published = k
        assert box.offer(cmd(k, "ctl", ux=float(k))) is None
        u = box.take(1.0)
        applied.append(None if u is None else u[0])
    assert applied == [None, None, 0.0, 1.0, 2.0, 3.0]


def test_realtime_delay_holds_a_command_back_for_its_wall_time():
    box = inbox(link=LinkSettings(delay_s=0.05))
    box.token("ctl", True)
    box.published = 0
    box.offer(cmd(0, "ctl", ux=5.0))
    assert box.take(1.0) is None  # still on the wire

    deadline = time.perf_counter() + 5.0
    while (u := box.take(1.0)) is None and time.perf_counter() < deadline:
        time.sleep(0.005)
    assert u is not None and np.isclose(u[0], 5.0)


def test_the_round_trip_runs_from_a_states_put_to_its_answers_arrival():
    box = inbox()
    box.token("ctl", True)
    box.sent(0, 10.0)
    box.sent(1, 10.005)
    box.sent(2, 10.010)
    assert box.offer(cmd(1, "ctl"), arrived=10.0062) is None  # answers state 1, late
    assert box.offer(cmd(2, "ctl"), arrived=10.0104) is None
    assert box.offer(cmd(2, "ctl"), arrived=10.02)[0] == "late"  # a duplicate: no round trip
    assert box.offer(cmd(2, "other"), arrived=10.02)[0] == "foreign"
    assert np.allclose(box.take_round_trips(), [1200.0, 400.0])
    assert box.take_round_trips() == []  # each is reported once
