"""The sim node holds the inverted pole through a cut: its controller killed mid-move
(SIGKILL), the rig's own LQR (sim/safe_action.py) keeps the pole upright until a new
controller takes over, which then holds it on."""

from __future__ import annotations

import dataclasses
import signal

import numpy as np
import pytest

import model
from antisway import bus
from antisway.config import load_config
from antisway.messages import Command, SimStatus, Target, Truth
from sim import Simulator
from tests.helpers.live import Collector, wait_alive

pytestmark = pytest.mark.slow

#: A short answer deadline: after the kill the lockstep sim steps once per timeout, so
#: 1.5 s of cut (300 steps) take 15 s of wall time.
TIMEOUT_S = 0.05


def sway(x) -> float:
    return float(model.sway_deg(x, 0.5))


def truths_from(truths: Collector, seq: int) -> list[Truth]:
    return sorted((s for s in truths.snapshot() if s.seq >= seq), key=lambda s: s.seq)


def test_a_killed_controller_leaves_the_pole_upright_until_the_next_one_takes_over(
    spawn, write_config, tool_session, bus_keys
):
    path = write_config(sim={"mode": "lockstep", "command_timeout_s": TIMEOUT_S})
    cfg = load_config(path)
    sim = spawn(["sim", "--config", path])
    sim.wait_for_output("listening on")
    wait_alive(tool_session, bus_keys.alive_sim)
    truths = Collector(tool_session, bus_keys.truth, Truth)
    cmds = Collector(tool_session, bus_keys.cmd, Command)
    statuses = Collector(tool_session, bus_keys.status, SimStatus)
    first = spawn(["controller", "--config", path])
    cmds.wait_for(lambda c: True, 60.0, "the first controller's commands")

    # Mid-move, the pole leaning to accelerate the load: the controller dies. (The
    # commands may arrive before the first truth does: wait for one.)
    truths.wait_for(lambda s: True, 30.0, "the sim's truths")
    t0 = max(s.t for s in truths.snapshot()) + 0.2
    bus.publish(
        bus.declare_publisher(tool_session, bus_keys.target, "target"),
        Target(seq=0, t=t0, position=(0.5, 0.0, 0.0)),
    )
    truths.wait_for(lambda s: s.t >= t0 + 0.4, 30.0, "the move under way")
    first.stop(signal.SIGKILL)
    statuses.wait_for(lambda s: s.safe_action and s.controller is None, 30.0, "the safe action")
    last = max(c.seq for c in cmds.snapshot())  # the last state it answered
    cut = truths.wait_for(lambda s: s.seq == last + 1, 10.0, "the state the cut starts from")
    assert np.linalg.norm(cut.x[model.VEL]) > 0.1, "cut mid-move"
    truths.wait_for(lambda s: s.seq >= cut.seq + 300, 60.0, "1.5 s of cut")

    held = truths_from(truths, cut.seq)[:301]
    assert [s.seq for s in held] == list(range(cut.seq, cut.seq + 301))
    assert all(s.fault is None for s in held)
    x = np.array([s.x for s in held])
    low, high = cfg.controller.limits.workspace_min, cfg.controller.limits.workspace_max
    assert np.all(x[:, model.POS] > low) and np.all(x[:, model.POS] < high)
    assert max(sway(s) for s in x) < 20.0
    assert sway(x[-1]) < 1.0 and np.linalg.norm(x[-1][model.VEL]) < 0.3

    # The former safe action (braking only) would have dropped this very pole.
    settings = dataclasses.replace(cfg.sim, initial_state=tuple(cut.x))
    braked = Simulator(cfg.truth, settings, cfg.sim_dt)
    while braked.fault is None and braked.t < 1.5:
        weight = np.array([0.0, 0.0, cfg.truth.total_mass * cfg.truth.g])
        braked.step(weight - cfg.sim.brake_gain * braked.state[model.VEL])
    assert braked.fault is not None and braked.fault.kind == "fall"

    # A new controller takes the rig over from the hold and keeps the pole up.
    spawn(["controller", "--config", path])
    back = statuses.wait_for(
        lambda s: s.t > held[-1].t and s.controller is not None and not s.safe_action,
        60.0,
        "the new controller",
    )
    resumed = truths.wait_for(lambda s: s.t >= back.t, 10.0, "a state under it").seq
    truths.wait_for(lambda s: s.seq >= resumed + 400, 30.0, "2 s under the new controller")
    after = truths_from(truths, resumed)[:401]
    assert all(s.fault is None for s in after)
    assert max(sway(s.x) for s in after) < 16.0  # the single move's own bound
    assert sway(after[-1].x) < 1.0
    assert sim.popen.poll() is None
