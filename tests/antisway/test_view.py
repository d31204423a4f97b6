"""``antisway view``: a real Foxglove WebSocket client (``websockets``, subprotocol
``foxglove.sdk.v1``) against the view beside a real sim and controller; the layout file;
the parameters' bookkeeping."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from pathlib import Path

import pytest
import websockets
from foxglove import Parameter
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from antisway import view as view_module
from antisway.bus import free_port
from antisway.config import Config
from antisway.messages import Event
from antisway.view import Tuning, View, layout, tunables
from model import SWAY

REPO = Path(__file__).resolve().parents[2]
#: Generous: the machine is shared; the rates below are asserted within wide bounds.
TIMEOUT_S = 30.0


def test_the_shipped_layout_is_the_demo_rigs():
    shipped = (REPO / "docs" / "foxglove_layout.json").read_text(encoding="utf-8")
    assert shipped == layout("demo")
    data = json.loads(shipped)
    panels = json.dumps(data)
    for needed in ('"ThreeDee"', '"Plot"', '"Parameters"', "antisway/demo/scene"):
        assert needed in panels
    assert f"antisway/demo/truth.x[{SWAY.start}]" in panels and "antisway/demo/cmd.u[0]" in panels
    assert f"antisway/demo/estimate.x[{SWAY.start}]" in panels  # the estimate beside it


def test_the_tunables_are_the_controllers_weights_limits_and_reference_limits():
    values = tunables(Config())
    assert values["controller.weights.sway"] == 100.0
    assert values["controller.limits.force_max"] == [40.0, 40.0, 60.0]
    assert values["controller.reference.jerk"] == [20.0, 20.0, 20.0]
    assert {k.split(".")[1] for k in values} == {"weights", "limits", "reference"}
    assert "controller.dt" not in values and "controller.horizon" not in values


def test_the_parameters_follow_the_controllers_config_applied_events():
    tuning = Tuning(Config(), session=None)  # follow() needs neither session nor server
    reason = (
        "config/x.yaml changed: controller.weights.sway: 100.0 → 150.0; "
        "controller.limits.force_max: [40.0, 40.0, 60.0] → [30.0, 30.0, 60.0]; "
        "controller.horizon: 40 → 30"
    )
    tuning.follow(Event(seq=0, t=1.0, source="controller", kind="config_applied", reason=reason))
    assert tuning.values["controller.weights.sway"] == 150.0
    assert tuning.values["controller.limits.force_max"] == [30.0, 30.0, 60.0]
    assert "controller.horizon" not in tuning.values


def test_a_read_only_view_refuses_a_set_without_querying(capsys):
    tuning = Tuning(Config(), session=None, tune=False)  # a reload would need the session
    kept = tuning.on_set_parameters(None, [Parameter("controller.weights.sway", value=250.0)])
    assert [(p.name, p.get_value()) for p in kept] == [("controller.weights.sway", 100.0)]
    assert tuning.values["controller.weights.sway"] == 100.0
    assert "read-only view: restart it with --tune" in capsys.readouterr().err


@pytest.mark.parametrize(("tune", "role"), [(False, "viewer"), (True, "operator")])
def test_the_view_logs_in_as_the_viewer_unless_it_tunes(monkeypatch, tune, role):
    class Opened(Exception):
        pass

    def open_session(bus, *, listen, role=None):
        raise Opened(role)

    monkeypatch.setattr(view_module.bus, "open_session", open_session)
    with pytest.raises(Opened) as opened:
        View(Config(), "127.0.0.1", 0, tune=tune)
    assert opened.value.args == (role,)


def message_class(schema_b64: str, name: str):
    """The protobuf class ``name`` from an advertised schema (a FileDescriptorSet)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


class Client:
    """A Foxglove WebSocket protocol client: JSON ops out, JSON ops and binary
    message data (opcode 1: subscription id u32, timestamp u64, payload) in."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.ops: list[dict] = []  # every JSON op received
        self.data: dict[int, list[tuple[float, bytes]]] = {}  # subscription → (arrival, payload)

    async def send(self, **op) -> None:
        await self.ws.send(json.dumps(op))

    async def until(self, predicate, what: str, timeout: float = TIMEOUT_S):
        """Receive until ``predicate()`` is truthy (returned); fail after ``timeout`` s."""
        give_up = time.monotonic() + timeout
        while not (found := predicate()):
            left = give_up - time.monotonic()
            if left <= 0:
                pytest.fail(f"timed out after {timeout} s waiting for {what}")
            try:
                message = await asyncio.wait_for(self.ws.recv(), left)
            except TimeoutError:
                continue
            if isinstance(message, bytes):
                assert message[0] == 1, f"unexpected binary opcode {message[0]}"
                subscription, _stamp = struct.unpack_from("<IQ", message, 1)
                self.data.setdefault(subscription, []).append((time.monotonic(), message[13:]))
            else:
                self.ops.append(json.loads(message))
        return found

    def op(self, name: str, **fields):
        """The first received op ``name`` whose fields include ``fields``, else None."""
        return next(
            (
                o
                for o in self.ops
                if o["op"] == name and all(o.get(k) == v for k, v in fields.items())
            ),
            None,
        )

    def events(self, subscription: int) -> list[dict]:
        return [json.loads(payload) for _, payload in self.data.get(subscription, [])]


async def watch_and_tune(url: str, rig: str) -> None:
    prefix = f"antisway/{rig}/"
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        client = Client(ws)
        info = await client.until(lambda: client.op("serverInfo"), "serverInfo")
        assert "parameters" in info["capabilities"]

        def channels() -> dict[str, dict]:
            return {
                c["topic"]: c for o in client.ops if o["op"] == "advertise" for c in o["channels"]
            }

        topics = (
            "state", "truth", "estimate", "cmd", "reference", "plan", "status", "events", "scene"
        )  # fmt: skip
        await client.until(
            lambda: all(prefix + t in channels() for t in topics), "the advertised channels"
        )
        advertised = channels()
        for topic in topics[:-1]:
            channel = advertised[prefix + topic]
            assert (channel["encoding"], channel["schemaEncoding"]) == ("json", "jsonschema")
            assert channel["schemaName"] == f"antisway.{topic}"
            assert "properties" in json.loads(channel["schema"]) or "oneOf" in channel["schema"]
        scene = advertised[prefix + "scene"]
        assert (scene["schemaName"], scene["encoding"]) == ("foxglove.SceneUpdate", "protobuf")
        SceneUpdate = message_class(scene["schema"], "foxglove.SceneUpdate")

        ids = {"scene": 1, "truth": 2, "events": 3}
        await client.send(
            op="subscribe",
            subscriptions=[
                {"id": i, "channelId": advertised[prefix + t]["id"]} for t, i in ids.items()
            ],
        )
        # Rates: the sim runs in realtime at 200 Hz, the scene is drawn at 30 Hz of sim time.
        await client.until(
            lambda: min(len(client.data.get(i, [])) for i in (1, 2)) >= 10, "scene and states"
        )

        # Counted per second of sim time, so a loaded machine's slower pace does not count.
        def sim_t(i: int) -> float:
            return json.loads(client.data[2][i][1])["t"]

        counted = {i: len(client.data.get(i, [])) for i in (1, 2)}
        t_start = sim_t(counted[2] - 1)
        await client.until(lambda: sim_t(-1) - t_start >= 3.0, "3 s of sim time", 60)
        span = sim_t(-1) - t_start
        rate = {i: (len(client.data.get(i, [])) - counted[i]) / span for i in (1, 2)}
        assert 150 <= rate[2] <= 210, rate  # the truths (200 Hz), a slow client may miss some
        assert 20 <= rate[1] <= 40, rate  # the scene at 30 Hz of sim time
        state = json.loads(client.data[2][-1][1])
        assert len(state["x"]) == 10 and state["fault"] is None

        # The scene: the rig, and the MPC's plan once the controller has published one.
        def entities() -> set[str]:
            last = SceneUpdate.FromString(client.data[1][-1][1])
            return {e.id for e in last.entities}

        await client.until(lambda: {"rig", "plan"} <= entities(), "the rig and the plan drawn")
        rig_entity = next(
            e for e in SceneUpdate.FromString(client.data[1][-1][1]).entities if e.id == "rig"
        )
        assert rig_entity.frame_id == "world"
        assert len(rig_entity.cubes) == 1 and len(rig_entity.spheres) == 1

        # Parameters: the controller's settings, set through its live reload.
        name = "controller.weights.sway"
        await client.send(op="getParameters", parameterNames=[], id="all")
        values = await client.until(lambda: client.op("parameterValues", id="all"), "parameters")
        by_name = {p["name"]: p["value"] for p in values["parameters"]}
        assert by_name[name] == 100.0 and by_name["controller.limits.sway_deg"] == 20.0
        await client.send(op="subscribeParameterUpdates", parameterNames=[name])

        await client.send(
            op="setParameters", parameters=[{"name": name, "value": 250.0, "type": "float64"}],
            id="good",
        )  # fmt: skip
        reply = await client.until(lambda: client.op("parameterValues", id="good"), "the set")
        assert reply["parameters"] == [{"name": name, "type": "float64", "value": 250.0}]
        applied = await client.until(  # this set's (a length re-tune applies a config too)
            lambda: [
                e for e in client.events(3) if e["kind"] == "config_applied" and name in e["reason"]
            ],
            "the controller's config_applied event",
        )
        assert f"{name}: 100.0 → 250.0" in applied[0]["reason"]
        assert applied[0]["source"] == "controller"

        await client.send(op="setParameters", parameters=[{"name": name, "value": -5}], id="bad")
        reply = await client.until(lambda: client.op("parameterValues", id="bad"), "the bad set")
        assert reply["parameters"][0]["value"] == 250.0  # the value in force stays
        refusal = await client.until(
            lambda: client.op("status", level=2), "the refusal's status message"
        )
        assert "refused" in refusal["message"] and "must be >= 0" in refusal["message"]
        rejected = await client.until(
            lambda: [e for e in client.events(3) if e["kind"] == "config_rejected"],
            "the controller's config_rejected event",
        )
        assert "must be >= 0" in rejected[0]["reason"]

        await client.send(op="setParameters", parameters=[{"name": "controller.dt", "value": 0.01}])
        unknown = await client.until(
            lambda: next(
                (o for o in client.ops if o["op"] == "status" and "controller.dt" in o["message"]),
                None,
            ),
            "the refusal of a setting that is not tunable",
        )
        assert "not a tunable setting" in unknown["message"]


@pytest.mark.slow
def test_a_foxglove_client_watches_the_rig_live_and_tunes_the_controller(write_config, spawn, rig):
    config = write_config()  # realtime, 200 Hz
    sim = spawn(["sim", "--config", config])
    sim.wait_for_output("antisway sim:")
    controller = spawn(["controller", "--config", config])
    port = free_port()
    view = spawn(["view", "--config", config, "--port", str(port), "--tune"])
    view.wait_for_output(f"serving ws://127.0.0.1:{port}")
    controller.wait_for_output("antisway controller:")
    asyncio.run(asyncio.wait_for(watch_and_tune(f"ws://127.0.0.1:{port}", rig), 120))
    assert "applied: controller.weights.sway = 250.0" in view.output()
    assert view.stop() == 0, view.output()
