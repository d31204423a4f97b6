"""Property-based tests (hypothesis) of everything that reads outside input: the message
decoders, the config and scenario loaders, and the daemons' callbacks.

Whatever arrives — arbitrary bytes, wrong types, NaN and inf, huge numbers, deep nesting —
the answer is a value or the module's own error (MessageError, ConfigError), never
another exception; a node's callback never raises at all.
"""

from __future__ import annotations

import copy
import json
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from antisway import bus
from antisway.bus import free_port
from antisway.config import (
    BusSettings,
    Config,
    ConfigError,
    config_from_dict,
    config_reference,
    config_to_dict,
    load_config,
)
from antisway.messages import TOPICS, Command, MessageError, State, Target, decode, encode
from antisway.scenario import effective_config, load_scenario
from tests.helpers.live import wait_until

REPO = Path(__file__).resolve().parents[2]
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
)
json_values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=8), inner, max_size=6)
    ),
    max_leaves=25,
)

#: A valid example of every topic's message, as plain JSON data.
VALID = {
    "state": {
        "v": 1,
        "seq": 3,
        "t": 0.015,
        "samples": [{"channel": "sway", "t": 0.01, "values": [0.0, 0.001]}],
        "fault": None,
    },
    "truth": {"v": 1, "seq": 3, "t": 0.015, "x": [0.0] * 10, "fault": None},
    "estimate": {
        "v": 1,
        "seq": 3,
        "t": 0.015,
        "x": [0.0] * 10,
        "acts_at": 0.025,
        "disturbance": [0.0] * 5,
        "length": 0.5,
        "length_std": 0.01,
    },
    "cmd": {"v": 1, "seq": 3, "t": 0.015, "u": [1.0, 2.0, 21.0], "law": "mpc", "source": "ab"},
    "target": {"v": 1, "seq": 0, "t": 0.0, "position": [0.1, 0.0, 0.0]},
    "reference": {
        "v": 1,
        "seq": 0,
        "t": 0.0,
        "position": [0, 0, 0],
        "velocity": [0, 0, 0],
        "acceleration": [0, 0, 0],
        "done": False,
    },
    "plan": {
        "v": 1,
        "seq": 0,
        "t": 0.0,
        "t0": 0.0,
        "dt": 0.005,
        "end_effector": [[0, 0, 0]],
        "sphere": [[0, 0, 0.5]],
    },
    "status": {
        "v": 1,
        "seq": 0,
        "t": 0.0,
        "node": "sim",
        "mode": "realtime",
        "rate_hz": 200.0,
        "commands_received": 0,
        "commands_rejected": 0,
        "commands_late": 0,
        "fault": None,
        "safe_action": True,
    },
    "events": {
        "v": 1,
        "seq": 0,
        "t": 0.0,
        "source": "sim",
        "kind": "fault",
        "reason": "x",
    },
}


def decodes_or_refuses(kind: Any, payload: bytes) -> None:
    """``decode`` returns a message of ``kind`` that re-encodes, or raises MessageError."""
    try:
        msg = decode(kind, payload)
    except MessageError as exc:
        assert str(exc)  # says why
        return
    assert decode(kind, encode(msg)) == msg  # a decoded message is a valid one


def test_the_valid_examples_decode():
    for topic, data in VALID.items():
        decode(TOPICS[topic], json.dumps(data).encode())


@FAST
@given(topic=st.sampled_from(sorted(TOPICS)), payload=st.binary(max_size=300))
def test_arbitrary_bytes_decode_or_raise_message_error(topic, payload):
    decodes_or_refuses(TOPICS[topic], payload)


@FAST
@given(topic=st.sampled_from(sorted(TOPICS)), value=json_values)
def test_arbitrary_json_decodes_or_raises_message_error(topic, value):
    decodes_or_refuses(TOPICS[topic], json.dumps(value).encode())  # NaN, Infinity included


@FAST
@given(topic=st.sampled_from(sorted(TOPICS)), data=st.data())
def test_a_valid_message_with_one_field_replaced_decodes_or_raises(topic, data):
    message = copy.deepcopy(VALID[topic])
    field = data.draw(st.sampled_from([*message, "extra"]))
    message[field] = data.draw(json_values)
    decodes_or_refuses(TOPICS[topic], json.dumps(message).encode())


@pytest.mark.parametrize(
    "payload",
    [
        b"[" * 100_000 + b"]" * 100_000,
        b'{"a":' * 50_000 + b"1" + b"}" * 50_000,
        b'{"v":1,"seq":1' + b"0" * 5000 + b',"t":0,"u":[1,2,3],"law":"mpc"}',
        b'{"v":1,"seq":1,"t":1e400,"u":[1,2,3],"law":"mpc"}',
        b'{"v":1,"seq":1,"t":0,"u":[1e308,-1e308,1e-320],"law":"' + b"x" * 1_000_000 + b'"}',
        b'{"v":1,"seq":1,"t":0,"u":[Infinity,NaN,-Infinity],"law":"mpc"}',
        b'{"v":1,"seq":1,"t":0,"u":[1,2,3],"law":"mpc","source":"\\ud800"}',
        "\u00e9\u0000\ufffe".encode("utf-16"),
    ],
    ids=[
        "deep-list",
        "deep-dict",
        "huge-int",
        "float-overflow",
        "huge",
        "nan",
        "surrogate",
        "utf16",
    ],
)
def test_hostile_payloads_raise_message_error_or_decode(payload):
    for kind in TOPICS.values():
        decodes_or_refuses(kind, payload)


# -- config -------------------------------------------------------------------------
KEYS = [key for key, *_ in config_reference()]


def builds_or_refuses(make) -> Config | None:
    try:
        return make()
    except ConfigError as exc:
        assert exc.errors and all(isinstance(e, str) and e for e in exc.errors)
        return None


def set_path(data: dict, dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    for part in parents:
        data = data.setdefault(part, {})
    data[last] = value


@FAST
@given(value=json_values)
def test_an_arbitrary_config_mapping_builds_or_raises_config_error(value):
    builds_or_refuses(lambda: config_from_dict(value, "(test)"))
    builds_or_refuses(lambda: config_from_dict({"sim": value, "bus": value}, "(test)"))


@FAST
@given(key=st.sampled_from(KEYS), value=json_values)
def test_any_key_set_to_anything_builds_or_names_the_key(key, value):
    data = config_to_dict(Config())
    set_path(data, key, value)
    cfg = builds_or_refuses(lambda: config_from_dict(data, "(test)"))
    if cfg is None:
        with pytest.raises(ConfigError) as caught:
            config_from_dict(data, "(test)")
        assert any(key.split(".")[0] in e or "(config)" in e for e in caught.value.errors)


@FAST
@given(key=st.sampled_from(KEYS), value=st.text(max_size=40))
def test_any_set_override_builds_or_raises_config_error(key, value):
    builds_or_refuses(lambda: load_config(None, [f"{key}={value}"]))


@FAST
@given(text=st.text(max_size=300) | st.binary(max_size=300).map(lambda b: b.decode("latin-1")))
def test_an_arbitrary_config_file_loads_or_raises_config_error(text, tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "c.yaml"
    path.write_text(text, encoding="utf-8")
    builds_or_refuses(lambda: load_config(path))


def test_deeply_nested_and_huge_yaml_raise_config_error(tmp_path):
    for i, text in enumerate(
        [
            "a: " + "[" * 5000 + "]" * 5000,
            "sim: " + "{a: " * 3000 + "1" + "}" * 3000,
            "sim: {rate_hz: 1" + "0" * 5000 + "}",
            "sim: {rate_hz: 1e400}",
            "sim: {rate_hz: .nan}",
            "controller: {dt: -.inf}",
            "x: &a [*a]",
            "a: &a [" + ",".join(["*a"] * 50) + "]",
        ]
    ):
        path = tmp_path / f"c{i}.yaml"
        path.write_text(text, encoding="utf-8")
        with pytest.raises(ConfigError):
            load_config(path)


# -- scenarios ----------------------------------------------------------------------
SCENARIO = yaml.safe_load((REPO / "config" / "scenarios" / "push.yaml").read_text())
SCENARIO["targets"] = [{"t": 0.2, "position": [0.5, 0.0, 0.0]}]
SCENARIO_KEYS = [
    "name",
    "duration_s",
    "targets",
    "disturbances",
    "pass",
    "config",
    "initial_state",
    "initial_tilt_deg",
    "pass.max_sway_deg",
    "targets.0",
    "disturbances.0",
    "disturbances.0.impulse",
    "targets.0.position",
]


def set_scenario_path(data: dict, dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    node: Any = data
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node[part]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


@FAST
@given(key=st.sampled_from(SCENARIO_KEYS), value=json_values)
def test_a_scenario_with_any_value_anywhere_loads_or_raises_config_error(
    key, value, tmp_path_factory
):
    data = copy.deepcopy(SCENARIO)
    set_scenario_path(data, key, value)
    path = tmp_path_factory.mktemp("sc") / "s.yaml"
    path.write_text(json.dumps(data), encoding="utf-8")  # JSON is YAML
    scenario = builds_or_refuses(lambda: load_scenario(path))
    if scenario is not None:
        builds_or_refuses(lambda: effective_config(scenario, Config(), (), None))


@FAST
@given(text=st.text(max_size=300))
def test_an_arbitrary_scenario_file_loads_or_raises_config_error(text, tmp_path_factory):
    path = tmp_path_factory.mktemp("sc") / "s.yaml"
    path.write_text(text, encoding="utf-8")
    builds_or_refuses(lambda: load_scenario(path))


# -- the daemons' callbacks -----------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)


@pytest.fixture(scope="module")
def nodes():
    """A sim node and a controller node in this process, on a free port (not running:
    their callbacks are called directly)."""
    from antisway.controller_node import ControllerNode
    from antisway.sim_node import SimNode

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = Config(
        bus=BusSettings(rig=f"prop-{free_port()}", listen=(endpoint,), connect=(endpoint,))
    )
    sim = SimNode(cfg)
    controller = ControllerNode(cfg, None, (), False)
    yield sim, controller
    controller.close()
    sim.close()


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    t=finite,
    seq=st.integers(0, 2**63),
    u=vec3,
    source=st.text(max_size=40),
    payload=st.binary(max_size=200),
)
def test_the_sim_nodes_command_callbacks_never_raise(nodes, t, seq, u, source, payload):
    sim, _ = nodes
    sim._on_command(Command(seq=seq, t=t, u=u, law="mpc", source=source), time.perf_counter())
    sim._on_command(
        Command(seq=seq, t=t, u=u, law="mpc", source=str(sim.session.info.zid())),
        time.perf_counter(),
    )
    sim._on_bad_command("reason", payload)


plausible = st.floats(-100.0, 100.0)


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    x=st.tuples(*[plausible] * 6, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), plausible, plausible),
    t=st.floats(0.0, 1e6),
    seq=st.integers(0, 2**63),
    position=vec3,
    payload=st.binary(max_size=200),
)
def test_the_controller_nodes_callbacks_never_raise(nodes, x, t, seq, position, payload):
    _, controller = nodes
    loop = controller.loop  # the node's logic: what its callbacks feed
    loop.target(Target(seq=seq, t=t, position=position))
    loop.state(State.perfect(seq=seq, t=t, x=x), now=t)
    loop.bad_state("reason", payload, now=t)
    loop.bad_target("reason", payload, now=t)


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(x=st.tuples(*[finite] * 10), t=finite, seq=st.integers(0, 2**63))
def test_the_controller_answers_or_refuses_any_finite_state(nodes, x, t, seq):
    """Found here: positions of ~1e16 m made Ruckig raise its own error out of the
    node's state callback; the reference now refuses them as a TargetError, so the loop
    counts and reports the state."""
    _, controller = nodes
    loop = controller.loop
    before = loop.status().states_rejected
    cmd, _ = loop.state(State.perfect(seq=seq, t=t, x=x), now=0.0)
    assert cmd is not None or loop.status().states_rejected == before + 1 or not loop.active


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(payloads=st.lists(st.binary(max_size=100), min_size=1, max_size=5))
def test_a_subscriber_callback_never_raises_into_zenoh(nodes, payloads):
    """bus.subscribe's wrapper: a handler that raises does not kill the subscriber."""
    sim, _ = nodes
    seen = []

    def handler(msg):
        seen.append(msg)
        raise RuntimeError("a handler bug")

    key = f"{sim.keys.rig}/prop/cmd"
    sub = bus.subscribe(sim.session, key, Command, handler, lambda *_: seen.append(None))
    for payload in [*payloads, encode(Command(seq=0, t=0, u=(0, 0, 0), law="mpc"))]:
        sim.session.put(key, payload)
    wait_until(lambda: len(seen) == len(payloads) + 1, 10.0, "every sample handled")
    sub.undeclare()
