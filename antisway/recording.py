"""MCAP recordings of a rig's bus traffic, and reading them back.

One channel per topic (``antisway/<rig>/<topic>``), JSON message encoding, with the
topic's JSON schema from its pydantic model; payloads are stored exactly as they
arrived. Log time is the receive time (``time.time_ns()``), publish time the message's
sim time ``t`` (ns). A ``antisway/<rig>/scene`` channel (``foxglove.SceneUpdate``,
JSON) draws the end-effector (cube), the pole (line) and the sphere (sphere) at about
:data:`SCENE_HZ` of sim time, so a run replays in 3D in Foxglove (3D panel, fixed frame
``world``). Metadata records carry the effective config (``config``: ``{"yaml": ...}``),
and for runs the scenario and run facts (``scenario``, ``run``: ``{"json": ...}``).

    with Recorder(path, cfg) as rec:            # thread-safe: call add() from callbacks
        rec.add("antisway/demo/state", payload)
    recording = read_recording(path)            # decoded messages per topic
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer
from pydantic import TypeAdapter

from antisway.config import Config, config_from_dict, dump_yaml
from antisway.messages import TOPICS, MessageError, decode

#: Scene updates per second of sim time.
SCENE_HZ = 30.0

_COLOR = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in "rgba"},
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_POSE = {
    "type": "object",
    "properties": {
        "position": _VEC3,
        "orientation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}},
    },
}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_SHAPE = {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}
#: The part of Foxglove's ``foxglove.SceneUpdate`` JSON schema this module writes.
SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _TIME,
                    "frame_locked": {"type": "boolean"},
                    "metadata": {"type": "array", "items": {"type": "object"}},
                    "cubes": {"type": "array", "items": _SHAPE},
                    "spheres": {"type": "array", "items": _SHAPE},
                    "lines": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {
                                "type": {"type": "integer", "description": "0 line strip"},
                                "pose": _POSE,
                                "thickness": {"type": "number"},
                                "scale_invariant": {"type": "boolean"},
                                "points": {"type": "array", "items": _VEC3},
                                "color": _COLOR,
                                "colors": {"type": "array", "items": _COLOR},
                                "indices": {"type": "array", "items": {"type": "integer"}},
                            },
                        },
                    },
                },
            },
        },
    },
}


class Recorder:
    """Writes one MCAP file; :meth:`add` is thread-safe. Use as a context manager.

    Args:
        path: the .mcap file to write.
        cfg: the rig's config (its plant draws the scene; stored as metadata).
        metadata: extra metadata records, name → JSON-able data (stored as ``{"json": ...}``).
    """

    def __init__(self, path: str | Path, cfg: Config, metadata: dict[str, Any] | None = None):
        self.prefix = f"antisway/{cfg.bus.rig}/"
        self.count = 0
        self._truth = cfg.truth
        self._lock = threading.Lock()
        self._file = open(path, "wb")  # closed in close()
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="antisway")
        self._writer.add_metadata("config", {"yaml": dump_yaml(cfg)})
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)
        self._channels: dict[str, int] = {}
        self._scene = self._channel(
            self.prefix + "scene", "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA
        )
        self._next_scene_t = -math.inf
        self._closed = False

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_metadata(self, name: str, data: Any) -> None:
        """A metadata record ``name`` holding ``{"json": json.dumps(data)}``."""
        with self._lock:
            self._writer.add_metadata(name, {"json": json.dumps(data)})

    def add(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        """Record ``payload`` received on ``key`` (now, unless ``log_time_ns`` is given)."""
        log_time = time.time_ns() if log_time_ns is None else log_time_ns
        try:
            data = json.loads(payload)
            t = data.get("t") if isinstance(data, dict) else None
        except (ValueError, UnicodeDecodeError):
            data, t = None, None
        publish = int(t * 1e9) if isinstance(t, int | float) and math.isfinite(t) else log_time
        with self._lock:
            if self._closed:
                return
            channel = self._channels.get(key)
            if channel is None:
                topic = key.removeprefix(self.prefix)
                kind = TOPICS.get(topic)
                schema = TypeAdapter(kind).json_schema() if kind is not None else None
                name = f"antisway.{topic}" if kind is not None else ""
                channel = self._channel(key, name, schema)
            self._writer.add_message(channel, log_time, bytes(payload), max(publish, 0))
            self.count += 1
            if key == self.prefix + "state" and isinstance(data, dict):
                self._add_scene(data, log_time, publish)

    def close(self) -> None:
        """Finish the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()

    def _channel(self, topic: str, schema_name: str, schema: dict | None) -> int:
        schema_id = 0
        if schema is not None:
            schema_id = self._writer.register_schema(
                schema_name, "jsonschema", json.dumps(schema).encode()
            )
        channel = self._writer.register_channel(topic, "json", schema_id)
        self._channels[topic] = channel
        return channel

    def _add_scene(self, state: dict, log_time: int, publish: int) -> None:
        x = state.get("x")
        t = state.get("t")
        if not (isinstance(x, list) and len(x) == 10 and isinstance(t, int | float)):
            return
        if t < self._next_scene_t:
            return
        self._next_scene_t = max(self._next_scene_t + 1.0 / SCENE_HZ, t)
        scene = scene_update(x, self._truth.l, self._truth.sign, log_time)
        self._writer.add_message(self._scene, log_time, json.dumps(scene).encode(), publish)


def scene_update(x: list[float], length: float, sign: float, stamp_ns: int) -> dict:
    """A ``foxglove.SceneUpdate`` drawing state ``x`` (10,): end-effector cube, pole line,
    sphere; ``length`` the pole's l (m), ``sign`` +1 inverted / −1 hanging."""
    a = x[0:3]
    z_ab = sign * math.sqrt(max(length**2 - x[6] ** 2 - x[7] ** 2, 0.0))
    b = [a[0] + x[6], a[1] + x[7], a[2] + z_ab]
    stamp = {"sec": stamp_ns // 10**9, "nsec": stamp_ns % 10**9}
    size = 0.16 * length

    def pose(p: list[float]) -> dict:
        return {
            "position": dict(zip("xyz", p, strict=True)),
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        }

    def color(r: float, g: float, b_: float) -> dict:
        return {"r": r, "g": g, "b": b_, "a": 1.0}

    entity = {
        "timestamp": stamp,
        "frame_id": "world",
        "id": "rig",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "cubes": [
            {"pose": pose(a), "size": dict.fromkeys("xyz", size), "color": color(0.3, 0.5, 0.9)}
        ],
        "spheres": [
            {
                "pose": pose(b),
                "size": dict.fromkeys("xyz", size * 0.6),
                "color": color(0.9, 0.3, 0.2),
            }
        ],
        "lines": [
            {
                "type": 0,
                "pose": pose([0.0, 0.0, 0.0]),
                "thickness": 0.01,
                "scale_invariant": False,
                "points": [dict(zip("xyz", p, strict=True)) for p in (a, b)],
                "color": color(0.2, 0.2, 0.2),
                "colors": [],
                "indices": [],
            }
        ],
    }
    return {"deletions": [], "entities": [entity]}


@dataclass
class Recording:
    """A recording read back.

    Attributes:
        messages: topic name (``state``, ``cmd``, ...) → [(log time ns, decoded message)],
            in log-time order; payloads that do not decode are left out and counted.
        metadata: metadata name → its decoded data (``config``: a Config; others: JSON).
        undecodable: topic → count of payloads that did not decode.
    """

    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    undecodable: dict[str, int] = field(default_factory=dict)

    @property
    def config(self) -> Config:
        """The rig's config, from the ``config`` metadata."""
        return self.metadata["config"]


def read_recording(path: str | Path) -> Recording:
    """Read the MCAP file ``path`` written by :class:`Recorder`. Raises ValueError for a file
    that is not one (naming it)."""
    import yaml

    out = Recording()
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for record in reader.iter_metadata():
                if record.name == "config":
                    data = yaml.safe_load(record.metadata["yaml"])
                    out.metadata["config"] = config_from_dict(data, f"{path}: config metadata")
                elif "json" in record.metadata:
                    out.metadata[record.name] = json.loads(record.metadata["json"])
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                topic = channel.topic.rsplit("/", 1)[-1]
                kind = TOPICS.get(topic)
                if kind is None:
                    continue
                try:
                    msg = decode(kind, message.data)
                except MessageError:
                    out.undecodable[topic] = out.undecodable.get(topic, 0) + 1
                    continue
                out.messages.setdefault(topic, []).append((message.log_time, msg))
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e.strerror or e}") from None
    except Exception as e:  # mcap raises its own types for a file that is not MCAP
        raise ValueError(f"{path}: not an antisway MCAP recording: {e}") from None
    if "config" not in out.metadata:
        raise ValueError(f"{path}: no config metadata: not written by antisway")
    return out
