"""The link's delay from the sim's round trips (antisway/link_delay.py), and the
controller compensating at least that."""

from __future__ import annotations

import numpy as np
import pytest

from antisway.config import load_config
from antisway.link_delay import KEPT, LinkDelay
from controller import AntiSwayController

DT = 0.005


def test_round_trips_within_a_period_need_no_delay():
    link = LinkDelay(DT, 20)
    assert link.update([1500.0, 2500.0, 4900.0]) is None and link.steps == 0


def test_the_delay_covers_nine_in_ten_round_trips_once_two_statuses_agree():
    link = LinkDelay(DT, 20)
    statuses = [np.linspace(17e3, 31e3, 40).tolist()] * 3  # 24 ms ± 7 ms
    assert link.update(statuses[0]) is None  # one status says 5 periods: not yet
    # 90 % of 17–31 ms lie within 29.6 ms: such a command reaches the rig before the
    # sixth period's end, in time for the period 5 after the one it answers
    assert link.update(statuses[1]) == 5
    assert link.update(statuses[2]) is None and link.steps == 5
    for _ in range(KEPT // 40):  # the link heals: the old round trips age out
        link.update([2000.0] * 40)
    assert link.steps == 0


def test_a_single_outlying_status_does_not_move_it():
    link = LinkDelay(DT, 20)
    link.update([2000.0] * 40)
    assert link.update([2000.0] * 40 + [90e3] * 400) is None  # one burst of late ones
    assert link.steps == 0


def test_malformed_round_trips_are_ignored_and_the_delay_is_bounded():
    link = LinkDelay(DT, 8)
    assert link.update(["x", None, -5.0, float("nan"), 1e12]) is None
    assert link.steps == 0
    link.update([1e6] * 40)
    assert link.update([1e6] * 40) == 8  # a second late: at most the longest kept


@pytest.mark.parametrize("identify", [True, False])
def test_the_controller_compensates_at_least_the_links_delay(identify):
    cfg = load_config(None, [f"controller.delay.identify={str(identify).lower()}"])
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    state = np.zeros(10)
    ctl.step(0.0, state)
    ctl.set_delay_floor(3)
    ctl.step(DT, state)
    assert ctl.delay_steps == 3
    ctl.set_delay(5)  # a told delay above it wins
    ctl.step(2 * DT, state)
    assert ctl.delay_steps == 5
    ctl.set_delay(0)
    ctl.step(3 * DT, state)
    assert ctl.delay_steps == 3
    with pytest.raises(ValueError, match=">= 0"):
        ctl.set_delay_floor(-1)
