"""The message codec: round trips, and every class of rejection with its reason."""

from __future__ import annotations

import json
import math
import typing

import pytest

from antisway.messages import (
    TOPICS,
    Command,
    Estimate,
    Event,
    EventKind,
    FaultInfo,
    MessageError,
    Plan,
    ReferenceSample,
    SimStatus,
    State,
    Status,
    Target,
    Truth,
    decode,
    encode,
)

X = [0.1, -0.2, 0.3, 1.5, -2.5, 0.0, 0.01, -0.02, 0.5, -1e-9]

EXAMPLES = {
    "state": State.perfect(seq=7, t=0.035, x=X),
    "truth": Truth(seq=7, t=0.035, x=X),
    "estimate": Estimate(seq=7, t=0.035, x=X, acts_at=0.045, disturbance=(0.1, 0, 0, 0.02, 0)),
    "cmd": Command(seq=7, t=0.035, u=(1.0, -2.0, 21.582), law="mpc"),
    "target": Target(seq=0, t=1.0, position=(0.3, 0.0, 0.2), velocity=(0.5, 0.5, 0.5)),
    "reference": ReferenceSample(
        seq=3,
        t=2.0,
        position=(0.1, 0, 0),
        velocity=(0.2, 0, 0),
        acceleration=(1.0, 0, 0),
        done=False,
    ),
    "plan": Plan(
        seq=1,
        t=0.5,
        t0=0.5,
        dt=0.005,
        end_effector=[(0, 0, 0), (0.01, 0, 0)],
        sphere=[(0, 0, 0.5), (0.01, 0, 0.5)],
    ),
    "status": SimStatus(
        seq=2,
        t=0.4,
        mode="lockstep",
        rate_hz=950.0,
        commands_received=80,
        commands_rejected=1,
        commands_late=0,
        fault=FaultInfo(kind="fall", reason="sway angle 61° exceeded 60°", t=0.4),
        safe_action=False,
    ),
    "events": Event(seq=0, t=0.1, source="sim", kind="bad_message", topic="cmd", reason="u: x"),
}


@pytest.mark.parametrize("topic", sorted(EXAMPLES))
def test_round_trip_is_exact(topic):
    msg = EXAMPLES[topic]
    payload = encode(msg)
    assert b", " not in payload and b'": ' not in payload  # compact JSON
    assert json.loads(payload)["v"] == 1
    assert decode(TOPICS[topic], payload) == msg


def test_every_topic_has_an_example():
    assert set(EXAMPLES) == set(TOPICS)


def test_python_construction_accepts_lists_and_numpy_floats():
    np = pytest.importorskip("numpy")
    msg = Truth(seq=np.int64(1), t=np.float64(0.5), x=np.arange(10.0).tolist())
    assert msg.x == tuple(float(i) for i in range(10))


def test_a_perfect_state_is_every_channel_of_the_state_measured_now():
    msg = decode(State, encode(State.perfect(seq=3, t=0.5, x=X)))
    assert [s.channel for s in msg.samples] == ["position", "velocity", "sway", "sway_rate"]
    assert all(s.t == 0.5 for s in msg.samples)
    assert sum((s.values for s in msg.samples), ()) == tuple(X)


def test_a_sample_has_its_channels_number_of_values():
    good = {"channel": "sway", "t": 0.4, "values": [0.01, 0.02]}
    state = {"v": 1, "seq": 1, "t": 0.5, "samples": [good]}
    assert decode(State, json.dumps(state).encode()).measurement()[0].t == 0.4
    for bad, reason in (
        ({**good, "values": [0.01, 0.02, 0.0]}, "samples.0.sway.values: .*at most 2"),
        ({**good, "channel": "angle"}, "samples.0: Input tag 'angle'"),
        ({**good, "t": None}, "samples.0.sway.t"),
    ):
        with pytest.raises(MessageError, match=reason):
            decode(State, json.dumps({**state, "samples": [bad]}).encode())


def test_huge_finite_values_are_valid():
    msg = decode(Command, b'{"v":1,"seq":0,"t":0,"u":[1e308,-1e308,0],"law":"mpc"}')
    assert msg.u == (1e308, -1e308, 0.0)


def cmd(**changes) -> bytes:
    base = {"v": 1, "seq": 4, "t": 0.02, "u": [0.0, 0.0, 21.6], "law": "mpc"}
    base.update(changes)
    return json.dumps({k: v for k, v in base.items() if v is not ...}).encode()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"not json", "message: Invalid JSON"),
        (b"\xff\xfe", "message: Invalid JSON"),
        (b"[1, 2, 3]", "message: Input should be an object"),
        (
            b'{"v":1,"seq":4,"t":0,"u":[0,NaN,0],"law":"mpc"}',
            "u.1: Input should be a finite number",
        ),
        (b'{"v":1,"seq":4,"t":0,"u":[Infinity,0,0],"law":"mpc"}', "u.0: Input should be a finite"),
        (b'{"v":1,"seq":4,"t":0,"u":[1e309,0,0],"law":"mpc"}', "u.0: Input should be a finite"),
        (b'{"v":1,"seq":4,"t":NaN,"u":[0,0,0],"law":"mpc"}', "t: Input should be a finite number"),
        (cmd(u=[1.0, 2.0]), "u: Tuple should have at least 3 items"),
        (cmd(u=[1.0, 2.0, 3.0, 4.0]), "u: Tuple should have at most 3 items"),
        (cmd(u=[1.0, "2", 3.0]), "u.1: Input should be a valid number"),
        (cmd(u=[1.0, True, 3.0]), "u.1: Input should be a valid number"),
        (cmd(u=None), "u: Input should be a valid array"),
        (cmd(seq=4.0), "seq: Input should be a valid integer"),
        (cmd(seq="4"), "seq: Input should be a valid integer"),
        (cmd(seq=-1), "seq: Input should be greater than or equal to 0"),
        (cmd(law=""), "law: Input should be 'mpc', 'shifted' or 'lqr'"),
        (cmd(law="pid"), "law: Input should be 'mpc', 'shifted' or 'lqr'"),
        (cmd(law=3), "law: Input should be 'mpc', 'shifted' or 'lqr'"),
        (cmd(gain=2), "gain: Extra inputs are not permitted"),
        (cmd(v=2), "v: Input should be 1"),
        (cmd(v=...), "v: Field required"),
        (cmd(u=...), "u: Field required"),
    ],
)
def test_command_rejections_name_the_field(payload, reason):
    with pytest.raises(MessageError) as info:
        decode(Command, payload)
    assert str(info.value).startswith(reason), str(info.value)


def test_truth_needs_exactly_ten_finite_values():
    with pytest.raises(MessageError, match=r"^x: Tuple should have at least 10 items"):
        decode(Truth, encode(Truth(seq=0, t=0, x=X))[:-40] + b"]}")
    payload = json.dumps({"v": 1, "seq": 0, "t": 0, "x": [*X, 0.0]}).encode()
    with pytest.raises(MessageError, match=r"^x: Tuple should have at most 10 items"):
        decode(Truth, payload)


def test_several_errors_are_summarised():
    with pytest.raises(MessageError) as info:
        decode(Command, b'{"v":3,"seq":-1,"t":"a","u":[],"law":""}')
    assert str(info.value).count(";") == 2 and str(info.value).endswith("(+2 more)")


def test_status_is_discriminated_on_node():
    payload = encode(EXAMPLES["status"])
    assert isinstance(decode(Status, payload), SimStatus)
    bad = payload.replace(b'"node":"sim"', b'"node":"robot"')
    with pytest.raises(MessageError, match="node"):
        decode(Status, bad)


@pytest.mark.parametrize(
    ("kind", "example", "field", "wrong", "allowed"),
    [
        (Command, "cmd", "law", "pid", {"mpc", "shifted", "lqr"}),
        (State, "state", "fault", "melted", {"fall", "domain", "non_finite", "travel_limit"}),
        (Event, "events", "kind", "hiccup", None),
    ],
)
def test_a_kind_outside_its_literal_is_refused_and_the_schema_lists_the_kinds(
    kind, example, field, wrong, allowed
):
    data = json.loads(encode(EXAMPLES[example]))
    data[field] = wrong
    with pytest.raises(MessageError, match=rf"^{field}: Input should be "):
        decode(kind, json.dumps(data))
    schema = json.dumps(kind.model_json_schema())
    for name in allowed or typing.get_args(EventKind):
        assert f'"{name}"' in schema


def test_a_status_with_an_unknown_law_or_fault_is_refused():
    data = json.loads(encode(EXAMPLES["status"]))
    data["fault"] = {"kind": "melted", "reason": "", "t": 0.0}
    with pytest.raises(MessageError, match=r"fault\.kind: Input should be 'fall'"):
        decode(Status, json.dumps(data))


def test_building_an_invalid_message_fails_too():
    with pytest.raises(ValueError, match="finite"):
        Command(seq=0, t=0, u=(math.nan, 0, 0), law="mpc")
    with pytest.raises(ValueError, match="dt"):
        Plan(seq=0, t=0, t0=0, dt=0, end_effector=[], sphere=[])
