"""The state's path, made leaner without changing what goes on the bus.

- ``encode`` takes the bytes from the serializer ``model_dump_json`` calls: the same
  bytes for every message, whatever its floats and text.
- ``decode`` calls the validator ``TypeAdapter.validate_json`` calls: the same message
  for a valid payload and the same :class:`MessageError` text for an invalid one as the
  codec had through the TypeAdapter (:func:`_reference_decode`).
- ``ControlLoop.answer`` defers the telemetry until after the command's put: its command
  and its telemetry are :meth:`ControlLoop.state`'s.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import TypeAdapter, ValidationError

from antisway.config import load_config
from antisway.control_loop import ControlLoop, telemetry_message
from antisway.messages import (
    TOPICS,
    Command,
    Event,
    MessageError,
    State,
    Target,
    decode,
    encode,
    sample_message,
)
from model.sensors import CHANNELS, Sample
from sim import Simulator
from tests.antisway.test_messages import EXAMPLES

floats = st.floats(allow_nan=False, allow_infinity=False)
texts = st.text(max_size=40)


def _reference_decode(kind: Any, payload: bytes) -> Any:
    """The codec's decode as it was, through ``TypeAdapter.validate_json``."""
    try:
        msg = TypeAdapter(kind).validate_json(payload, strict=True)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        where = [".".join(str(part) for part in e["loc"]) or "message" for e in errors[:3]]
        reasons = [f"{w}: {e['msg']}" for w, e in zip(where, errors, strict=False)]
        more = f" (+{len(errors) - 3} more)" if len(errors) > 3 else ""
        raise MessageError("; ".join(reasons) + more) from None
    if "v" not in msg.model_fields_set:
        raise MessageError("v: Field required")
    return msg


def _outcome(decoder, kind: Any, payload: bytes) -> tuple[str, Any]:
    try:
        msg = decoder(kind, payload)
    except MessageError as exc:
        return "error", str(exc)
    return "message", (type(msg), msg, msg.model_fields_set)


@st.composite
def samples(draw) -> list:
    """The wire samples of some channels, each with its number of values."""
    names = draw(st.lists(st.sampled_from(sorted(CHANNELS)), max_size=4, unique=True))
    out = []
    for name in names:
        n = len(range(10)[CHANNELS[name]])
        values = tuple(draw(st.lists(floats, min_size=n, max_size=n)))
        out.append(sample_message(Sample(name, draw(floats), values)))
    return out


states = st.builds(
    State,
    seq=st.integers(0, 2**63 - 1),
    t=floats,
    samples=samples(),
    fault=st.sampled_from([None, "fall", "non_finite"]),
)
vec3 = st.tuples(floats, floats, floats)
commands = st.builds(
    Command,
    seq=st.integers(0, 2**40),
    t=floats,
    u=vec3,
    law=st.sampled_from(["mpc", "shifted", "lqr"]),
    mode=st.sampled_from(["force", "speed"]),
    solve_time_us=st.none() | st.floats(0, 1e9),
    iterations=st.none() | st.integers(0, 10**6),
    source=texts,
    delay_steps=st.integers(0, 1000),
    ahead=st.lists(vec3, max_size=10),
)
events = st.builds(
    Event,
    seq=st.integers(0, 2**40),
    t=floats,
    source=st.sampled_from(["sim", "controller"]),
    kind=st.sampled_from(["bad_message", "fault", "config_applied"]),
    topic=st.none() | texts,
    reason=texts,
)


@settings(max_examples=300, deadline=None)
@given(msg=states | commands | events | st.sampled_from(list(EXAMPLES.values())))
def test_encode_is_model_dump_json_byte_for_byte(msg):
    assert encode(msg) == msg.model_dump_json().encode()


@settings(max_examples=300, deadline=None)
@given(msg=states | commands | events)
def test_a_valid_payload_decodes_as_through_the_type_adapter(msg):
    payload = encode(msg)
    kind = type(msg)
    assert _outcome(decode, kind, payload) == _outcome(_reference_decode, kind, payload)
    assert decode(kind, payload) == msg


#: JSON values to put where a field's value was (wrong types, lengths and numbers).
JUNK = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | floats
    | st.sampled_from(["position", "sway", "fall", "1.0", ""]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(texts, inner, max_size=3),
    max_leaves=8,
)


@st.composite
def broken_states(draw) -> bytes:
    """A valid state's JSON with one value replaced, one key dropped or added, or a
    non-finite number or bad bytes spliced in."""
    doc = json.loads(encode(draw(states)))
    node = doc
    path = draw(st.lists(st.integers(0, 5), max_size=3))
    for step in path:  # walk down into the samples and their values
        children = list(node.values()) if isinstance(node, dict) else node
        containers = [c for c in children if isinstance(c, dict | list) and c]
        if not containers:
            break
        node = containers[step % len(containers)]
    how = draw(st.sampled_from(["replace", "drop", "add", "splice"]))
    if isinstance(node, dict):
        key = draw(st.sampled_from(sorted(node)))
        if how == "replace":
            node[key] = draw(JUNK)
        elif how == "drop":
            del node[key]
        elif how == "add":
            node[draw(texts)] = draw(JUNK)
    elif node:
        i = draw(st.integers(0, len(node) - 1))
        if how == "replace":
            node[i] = draw(JUNK)
        elif how == "drop":
            del node[i]
        elif how == "add":
            node.append(draw(JUNK))
    text = json.dumps(doc, separators=(",", ":"))
    if how == "splice":
        at = draw(st.integers(0, len(text)))
        text = text[:at] + draw(st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", ","]))
        text += draw(st.sampled_from(["", text[at:]]))
    payload = text.encode()
    if draw(st.booleans()) and how == "splice":
        payload += draw(st.binary(max_size=4))
    return payload


@settings(max_examples=500, deadline=None)
@given(payload=broken_states() | st.binary(max_size=40))
def test_a_broken_state_fails_with_the_same_reason_as_through_the_type_adapter(payload):
    assert _outcome(decode, State, payload) == _outcome(_reference_decode, State, payload)


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_every_topic_decodes_as_through_the_type_adapter(topic):
    payload = encode(EXAMPLES[topic])
    kind = TOPICS[topic]
    assert _outcome(decode, kind, payload) == _outcome(_reference_decode, kind, payload)
    assert _outcome(decode, kind, payload[:-1]) == _outcome(_reference_decode, kind, payload[:-1])


def _states(path: str, steps: int) -> list[State]:
    """The states of a closed loop on the config at ``path`` (perfect forces from a loop
    of its own), with a new target at step 20."""
    cfg = load_config(path)
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    loop = ControlLoop(cfg)
    out = []
    for k in range(steps):
        if k == 20:
            loop.target(Target(seq=0, t=sim.t, position=[0.3, 0.1, 0.0]))
        state = State(seq=k, t=sim.t, samples=[sample_message(s) for s in sim.measure()])
        out.append(state)
        cmd, _ = loop.state(state, now=k * cfg.controller.dt)
        sim.step(cmd.u)
    return out


@pytest.mark.parametrize("path", ["config/default.yaml", "config/hanging.yaml"])
def test_an_answer_with_its_telemetry_after_the_put_is_the_state_s(path):
    cfg = load_config(path)
    whole, deferred = ControlLoop(cfg), ControlLoop(cfg)
    target = Target(seq=0, t=0.1, position=[0.3, 0.1, 0.0])
    whole.target(target)
    deferred.target(target)
    for k, state in enumerate(_states(path, 120)):
        now = k * cfg.controller.dt
        a, a_out = whole.state(state, now)
        b, telemetry = deferred.answer(state, now)
        timeless = {"solve_time_us": None}  # OSQP's own clock: never twice the same
        assert encode(a.model_copy(update=timeless)) == encode(b.model_copy(update=timeless))
        assert b.delay_steps == deferred.ctl.delay_steps  # the step's, as the command says
        b_out = telemetry()
        assert [item[0] for item in a_out] == [item[0] for item in b_out]
        for x, y in zip(a_out, b_out, strict=True):
            assert encode(telemetry_message(x, 0, state.t, cfg)) == encode(
                telemetry_message(y, 0, state.t, cfg)
            )
    assert np.array_equal(whole.ctl.estimate, deferred.ctl.estimate)
