"""The topic tools against a real sim process: ``echo`` prints its states, ``target``
reaches a subscriber (and says so when there is none)."""

from __future__ import annotations

import json
import signal

import pytest

from antisway.messages import State, Target, decode
from tests.helpers.live import Collector, wait_until

pytestmark = pytest.mark.slow


@pytest.fixture
def sim(write_config, spawn):
    """A realtime sim: the rig's meeting point, publishing states without a controller."""
    proc = spawn(["sim", "--config", write_config()])
    proc.wait_for_output("listening on")
    return proc


def test_echo_prints_decoded_states_and_exits_0_on_ctrl_c(sim, write_config, spawn):
    echo = spawn(["echo", "--config", write_config(), "state"])

    def state_lines() -> list[str]:
        return [line for line in echo.output().splitlines() if line.startswith("state {")]

    lines = wait_until(lambda: len(state_lines()) >= 3 and state_lines(), 30, "echoed states")
    state = decode(State, lines[0].removeprefix("state "))
    values = sum((sample.values for sample in state.samples), ())
    assert values == pytest.approx((0.0,) * 10, abs=1e-9)  # at rest, pole upright
    seqs = [json.loads(line.removeprefix("state "))["seq"] for line in lines]
    assert seqs == sorted(seqs)
    assert "status" not in echo.output()  # only the topic asked for
    assert echo.stop(signal.SIGINT) == 0, echo.output()


def test_echo_refuses_an_unknown_topic(write_config, spawn):
    echo = spawn(["echo", "--config", write_config(), "stat"])
    assert echo.popen.wait(30) == 2
    topics = "state, truth, estimate, cmd, target"
    assert f"unknown topic 'stat'; the topics are {topics}" in echo.output()


def test_target_publishes_one_message_a_subscriber_sees(
    sim, write_config, spawn, tool_session, bus_keys
):
    targets = Collector(tool_session, bus_keys.target, Target)
    tool = spawn(["target", "--config", write_config(), "0.1", "-0.2", "0.3"])
    assert tool.popen.wait(30) == 0, tool.output()
    msg = targets.wait_for(lambda m: True, 5.0, "the target")
    assert msg.position == (0.1, -0.2, 0.3)
    assert len(targets.snapshot()) == 1
    assert targets.errors == []


def test_target_without_a_controller_says_so(sim, write_config, spawn):
    tool = spawn(["target", "--config", write_config(), "--wait-s", "1", "0.1", "0.0", "0.0"])
    assert tool.popen.wait(30) == 1
    assert "nobody subscribes to" in tool.output() and "after 1 s" in tool.output()
    assert "nothing sent" in tool.output()
