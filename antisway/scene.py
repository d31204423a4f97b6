"""The rig on Foxglove channels: the one code path of the live view and the recording.

:class:`RigChannels` takes a rig's bus samples as they arrive (key, payload, receive
time) and logs them on a ``foxglove.Context``; whatever sinks the context has get them
alike — the MCAP file of :mod:`antisway.recording`, the WebSocket server of
:mod:`antisway.view` — so a replayed recording and the live view show the same:

- one channel per topic, ``antisway/<rig>/<topic>``, JSON message encoding, with the
  topic's JSON schema from its pydantic model (schema name ``antisway.<topic>``), the
  payload exactly as it arrived; ready for Foxglove's plot, table and raw-message panels;
- ``antisway/<rig>/scene``: the SDK's typed ``foxglove.SceneUpdate`` (protobuf), drawn by
  :func:`scene_update` at :data:`SCENE_HZ` of sim time, in frame ``world`` (the 3D
  panel's fixed frame): the rig's target frame (antisway/rig.py), the frame of the
  reference, the plan and the status's target, so a hoisting crane's load starts at the
  origin with its trolley ``plant.rope_length`` above it.

    channels = RigChannels(foxglove.Context(), cfg)   # then give the context its sinks
    channels.add("antisway/demo/state", payload, time.time_ns())
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import foxglove
import numpy as np
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)
from pydantic import TypeAdapter

from antisway.config import Config
from antisway.messages import (
    TOPICS,
    ControllerStatus,
    MessageError,
    Plan,
    ReferenceSample,
    Truth,
    decode,
)
from antisway.rig import Rig, rig_of

#: Scene updates per second of sim time.
SCENE_HZ = 30.0

#: The scene's frame: the 3D panel's fixed frame.
FRAME = "world"

_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_END_EFFECTOR = (0.3, 0.5, 0.9)
_POLE = (0.2, 0.2, 0.2)
_SPHERE = (0.9, 0.3, 0.2)
_REFERENCE = (0.2, 0.8, 0.3)


@dataclass
class Telemetry:
    """What the scene draws besides the state: the controller's latest telemetry.

    Attributes:
        reference: the reference's current position, m (3,), or None before one arrived.
        target: where the reference ends (the controller's status), m (3,), or None.
        plan: the last ``plan`` message (the MPC's predicted end-effector and sphere
            positions, m, N+1 of each), or None.
    """

    reference: tuple[float, ...] | None = None
    target: tuple[float, ...] | None = None
    plan: Plan | None = None


def _color(rgb: tuple[float, float, float], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)


def _pose(p) -> Pose:
    return Pose(
        position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=_IDENTITY
    )


def _line(points, rgb, thickness: float, alpha: float = 1.0) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineStrip,
        pose=_pose((0.0, 0.0, 0.0)),
        thickness=thickness,
        points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points],
        color=_color(rgb, alpha),
    )


def _box(p, size: float, rgb, alpha: float = 1.0) -> CubePrimitive:
    return CubePrimitive(
        pose=_pose(p), size=Vector3(x=size, y=size, z=size), color=_color(rgb, alpha)
    )


def _ball(p, size: float, rgb, alpha: float = 1.0) -> SpherePrimitive:
    return SpherePrimitive(
        pose=_pose(p), size=Vector3(x=size, y=size, z=size), color=_color(rgb, alpha)
    )


def scene_update(
    x: tuple[float, ...], rig: Rig, telemetry: Telemetry, stamp_ns: int
) -> SceneUpdate:
    """The scene at state ``x`` (10,) of ``rig`` (the simulated plant's), in its target frame:

    - entity ``rig``: the end-effector or trolley (cube, 0.16 of the pole's or the start's
      rope length), the pole or the rope at its present length (line) and the sphere or load;
    - ``reference`` (once known): the reference's current position (translucent cube) and
      its target (translucent sphere);
    - ``plan`` (once known): the MPC's predicted end-effector and sphere paths (lines).

    ``stamp_ns`` stamps every entity (ns since the epoch).
    """
    stamp = Timestamp(sec=stamp_ns // 10**9, nsec=stamp_ns % 10**9)
    size = 0.16 * float(np.linalg.norm(rig.rest_pole()))
    state = np.asarray(x, dtype=float)
    a, b = (rig.from_controller(point(state)) for point in (rig.pivot, rig.load))

    def entity(name: str, **primitives) -> SceneEntity:
        return SceneEntity(timestamp=stamp, frame_id=FRAME, id=name, **primitives)

    entities = [
        entity(
            "rig",
            cubes=[_box(a, size, _END_EFFECTOR)],
            spheres=[_ball(b, 0.6 * size, _SPHERE)],
            lines=[_line((a, b), _POLE, 0.01)],
        )
    ]
    if telemetry.reference is not None or telemetry.target is not None:
        cubes = (
            []
            if telemetry.reference is None
            else [_box(telemetry.reference, size, _REFERENCE, 0.35)]
        )
        balls = (
            []
            if telemetry.target is None
            else [_ball(telemetry.target, 0.5 * size, _REFERENCE, 0.5)]
        )
        entities.append(entity("reference", cubes=cubes, spheres=balls))
    if telemetry.plan is not None:
        plan = telemetry.plan
        entities.append(
            entity(
                "plan",
                lines=[
                    _line(plan.end_effector, _END_EFFECTOR, 0.006, 0.8),
                    _line(plan.sphere, _SPHERE, 0.006, 0.8),
                ],
            )
        )
    return SceneUpdate(entities=entities)


def topic_schema(topic: str) -> foxglove.Schema:
    """The JSON schema of ``topic`` (one of :data:`antisway.messages.TOPICS`), named
    ``antisway.<topic>``."""
    data = json.dumps(TypeAdapter(TOPICS[topic]).json_schema()).encode()
    return foxglove.Schema(name=f"antisway.{topic}", encoding="jsonschema", data=data)


class RigChannels:
    """A rig's topics and its scene as channels on ``context`` (see the module docstring).

    Not thread-safe: callers serialise :meth:`add` (the SDK's channels themselves are).

    Args:
        context: the Foxglove context whose sinks get every message.
        cfg: the rig's config: its bus.rig names the channels, its simulated plant
            (``cfg.truth``, antisway.rig) draws the scene.
    """

    def __init__(self, context: foxglove.Context, cfg: Config) -> None:
        self.prefix = f"antisway/{cfg.bus.rig}/"
        self._context = context
        self._rig = rig_of(cfg.truth)
        self._channels = {
            self.prefix + topic: foxglove.Channel(
                self.prefix + topic,
                schema=topic_schema(topic),
                message_encoding="json",
                context=context,
            )
            for topic in TOPICS
        }
        self._scene = SceneUpdateChannel(self.prefix + "scene", context=context)
        self._telemetry = Telemetry()
        self._next_scene_t = -math.inf
        self._last_t = -math.inf

    def add(self, key: str, payload: bytes, log_time_ns: int) -> None:
        """Log ``payload`` received on ``key`` at ``log_time_ns`` (ns since the epoch); a
        state draws the scene when one is due, the controller's telemetry updates it."""
        channel = self._channels.get(key)
        if channel is None:  # a key of the rig that is no topic: recorded as it came
            channel = foxglove.Channel(key, message_encoding="json", context=self._context)
            self._channels[key] = channel
        channel.log(bytes(payload), log_time=log_time_ns)
        topic = key.removeprefix(self.prefix)
        try:
            if topic == "truth":
                self._on_truth(decode(Truth, payload), log_time_ns)
            elif topic == "reference":
                self._telemetry.reference = decode(ReferenceSample, payload).position
            elif topic == "plan":
                self._telemetry.plan = decode(Plan, payload)
            elif topic == "status" and b'"controller"' in payload:
                self._telemetry.target = decode(ControllerStatus, payload).target
        except MessageError:
            pass  # logged as it came; only the scene ignores it

    def _on_truth(self, state: Truth, log_time_ns: int) -> None:
        if state.t < self._last_t:  # a restarted sim: its clock starts again
            self._next_scene_t = -math.inf
        self._last_t = state.t
        if state.t < self._next_scene_t:
            return
        self._next_scene_t = max(self._next_scene_t + 1.0 / SCENE_HZ, state.t)
        self._scene.log(
            scene_update(state.x, self._rig, self._telemetry, log_time_ns), log_time=log_time_ns
        )
