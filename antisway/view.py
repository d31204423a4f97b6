"""``antisway view``: a rig live in Foxglove, and its controller tuned from the panel.

A process of its own beside the daemons (the control loop pays one more Zenoh
subscriber, nothing else): it subscribes to ``antisway/<rig>/**`` and logs every sample
on the channels of :class:`antisway.scene.RigChannels` — the recording's, so a replayed
recording and the live view look the same — which the Foxglove SDK's WebSocket server
serves on ``ws://HOST:PORT`` (subprotocol ``foxglove.sdk.v1``): the typed 3D scene
``antisway/<rig>/scene`` and every topic as a JSON-schema channel.

**Tuning** (the server's Parameters capability, with ``--tune``): the controller's tunable settings,
``controller.weights.*``, ``controller.limits.*`` and ``controller.reference.*``
(:func:`tunables`), are parameters named by their config keys. A set goes to the
controller's live reload, a query on ``antisway/<rig>/config/reload`` whose payload is
the dotted overrides as JSON; the controller applies it (its ``events`` say
``config_applied``) or refuses it with the reason, which comes back as a server status
message (level error) while the parameter keeps the value in force. The values start
from the view's config — give it the controller's, as ``antisway run --view`` does — and
follow every ``config_applied`` event, so a reload by file or by another tool shows too.

**Logins**: the view watches as ``bus.credentials.viewer``, a read-only login; its
parameters then show the values in force but refuse a set (a status message says how to
tune). ``--tune`` (``tune=True``) logs in as ``bus.credentials.operator`` instead, the
login a secured router lets query the reload, and takes the sets.

The view declares the liveliness token ``antisway/<rig>/alive/view``. SIGINT or SIGTERM
stops it (exit 0); a port it cannot serve on exits 2, a Zenoh session that cannot open 1.
"""

from __future__ import annotations

import json
import re
import sys
import threading
import time
from typing import Any

import foxglove
import foxglove.layouts as fl
import zenoh
from foxglove import Parameter, ParameterType
from foxglove.websocket import Capability, ServerListener, StatusLevel

from antisway import bus
from antisway.config import Config, config_to_dict
from antisway.daemon import serve
from antisway.messages import Event, MessageError, decode
from antisway.scene import RigChannels
from model import NX, SWAY

#: The controller sections whose settings are offered as parameters.
TUNABLE_SECTIONS = ("weights", "limits", "reference")

#: How long a set waits for the controller's answer to its reload query, s.
RELOAD_TIMEOUT_S = 10.0

#: The id of the server status message that reports the last set.
STATUS_ID = "antisway-tuning"

# "controller.weights.sway: 100.0 → 200.0" in a config_applied event's reason.
_CHANGE = re.compile(r"(controller\.[\w.]+): (.+?) → (.+?)(?=; controller\.|$)")


def tunables(cfg: Config) -> dict[str, Any]:
    """The tunable settings of ``cfg``'s controller: dotted key → value (floats, ints,
    lists of floats), in the settings types' order."""
    controller = config_to_dict(cfg)["controller"]
    return {
        f"controller.{section}.{name}": value
        for section in TUNABLE_SECTIONS
        for name, value in controller[section].items()
    }


def _parameter(name: str, value: Any) -> Parameter:
    """A parameter typed so that a whole-valued float stays a float on the wire."""
    kind = None
    if isinstance(value, float):
        kind = ParameterType.Float64
    elif isinstance(value, list) and value and all(isinstance(v, float) for v in value):
        kind = ParameterType.Float64Array
    return Parameter(name, value=value, type=kind)


def _like(old: Any, new: Any) -> Any:
    """``new`` (as the panel sent it, e.g. 200 for 200.0) in the type of ``old``."""
    if isinstance(old, float):
        return float(new)
    if isinstance(old, list) and old and isinstance(old[0], float):
        return [float(v) for v in new]
    return new


class Tuning(ServerListener):
    """The parameters of the server: the controller's tunables, set through its reload.

    Args:
        cfg: the config whose controller settings are the values at start.
        session: the Zenoh session that sends the reload queries.
        tune: False: read-only, every set is refused (the viewer's login may not reload).
    """

    def __init__(self, cfg: Config, session: zenoh.Session, tune: bool = True) -> None:
        self.session = session
        self.tune = tune
        self.key = bus.keys(cfg.bus.rig).config_reload
        self.values = tunables(cfg)
        self.lock = threading.Lock()
        self.server: foxglove.WebSocketServer | None = None  # set once started

    def parameters(self, names: list[str] | None = None) -> list[Parameter]:
        """The parameters ``names`` (all if None or empty) with the values in force."""
        with self.lock:
            return [
                _parameter(name, value)
                for name, value in self.values.items()
                if not names or name in names
            ]

    def on_get_parameters(
        self, client: Any, param_names: list[str], request_id: str | None = None
    ) -> list[Parameter]:
        return self.parameters(param_names)

    def on_set_parameters(
        self, client: Any, parameters: list[Parameter], request_id: str | None = None
    ) -> list[Parameter]:
        """Send the known ones to the controller as one reload; returns the values in force."""
        if not self.tune:
            self._say(
                "read-only view: restart it with --tune to tune the controller (it then "
                "logs in as bus.credentials.operator)",
                StatusLevel.Error,
            )
            return self.parameters([p.name for p in parameters])
        unknown = [p.name for p in parameters if p.name not in self.values]
        wanted = {p.name: p.get_value() for p in parameters if p.name in self.values}
        if unknown:
            self._say(
                f"{', '.join(unknown)}: not a tunable setting (those are controller."
                f"{{{','.join(TUNABLE_SECTIONS)}}}.*)",
                StatusLevel.Error,
            )
        if wanted:
            shown = ", ".join(f"{k} = {json.dumps(v, default=repr)}" for k, v in wanted.items())
            error = self.reload(wanted)
            if error is None:
                with self.lock:
                    for name, value in wanted.items():
                        self.values[name] = _like(self.values[name], value)
                self._say(f"applied: {shown}", StatusLevel.Info)
            else:
                self._say(f"refused: {shown}: {error}", StatusLevel.Error)
        return self.parameters(list(wanted))

    def reload(self, overrides: dict[str, Any]) -> str | None:
        """Ask the controller to apply ``overrides``; None when it did, else the reason."""
        payload = json.dumps(overrides, default=repr)
        try:
            replies = list(self.session.get(self.key, payload=payload, timeout=RELOAD_TIMEOUT_S))
        except zenoh.ZError as exc:
            return f"the reload query failed: {exc}"
        if not replies:
            return f"no controller answered on {self.key} within {RELOAD_TIMEOUT_S:g} s"
        reply = replies[0]
        if reply.ok is not None:
            return None
        return reply.err.payload.to_string().removeprefix("--set: ")

    def follow(self, event: Event) -> None:
        """Take the values a ``config_applied`` event reports; publish those that changed."""
        changed = {}
        with self.lock:
            for name, _old, new in _CHANGE.findall(event.reason):
                if name not in self.values:
                    continue
                try:
                    value = _like(self.values[name], json.loads(new))
                except (ValueError, TypeError):
                    continue
                if value != self.values[name]:
                    self.values[name] = changed[name] = value
        if changed and self.server is not None:
            self.server.publish_parameter_values([_parameter(k, v) for k, v in changed.items()])

    def _say(self, message: str, level: StatusLevel) -> None:
        print(f"antisway view: {message}", file=sys.stderr, flush=True)
        if self.server is not None:
            self.server.remove_status([STATUS_ID])
            self.server.publish_status(message, level, id=STATUS_ID)


class View:
    """The view's session, channels and server; build it, :meth:`run`, then :meth:`close`.

    Args:
        cfg: the rig's config (bus, simulated plant for the scene, the controller's
            settings the parameters start from).
        host, port: where the WebSocket server listens (port 0: any free one).
        tune: take the panel's sets (log in as ``bus.credentials.operator``); else
            read-only (``bus.credentials.viewer``).

    Raises ValueError when the server cannot listen there, zenoh.ZError when the
    session cannot open.
    """

    def __init__(self, cfg: Config, host: str, port: int, tune: bool = False) -> None:
        self.stop = threading.Event()
        self.prefix = f"antisway/{cfg.bus.rig}/"
        self.context = foxglove.Context()
        self.channels = RigChannels(self.context, cfg)
        self.lock = threading.Lock()  # serialises the Zenoh callbacks' channel logging
        role = "operator" if tune else "viewer"
        self.session = bus.open_session(cfg.bus, listen=False, role=role)
        self.tuning = Tuning(cfg, self.session, tune)
        try:
            self.server = foxglove.start_server(
                name=f"antisway {cfg.bus.rig}",
                host=host,
                port=port,
                capabilities=[Capability.Parameters],
                server_listener=self.tuning,
                context=self.context,
            )
        except Exception as exc:  # the SDK's error for an address it cannot bind
            self.session.close()
            raise ValueError(f"cannot serve on {host}:{port}: {exc}") from None
        self.tuning.server = self.server
        self.host = host
        self.subscriber = self.session.declare_subscriber(self.prefix + "**", self._on_sample)
        self.token = self.session.liveliness().declare_token(self.prefix + "alive/view")

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.server.port}"

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        try:
            with self.lock:
                self.channels.add(key, payload, time.time_ns())
            if key == self.prefix + "events" and b"config_applied" in payload:
                self.tuning.follow(decode(Event, payload))
        except MessageError:
            pass  # served as it came
        except Exception as exc:  # a callback must never raise into Zenoh
            print(f"antisway view: error handling {key}: {exc!r}", file=sys.stderr)

    def run(self) -> None:
        while not self.stop.wait(0.2):
            pass

    def close(self) -> None:
        self.token.undeclare()
        self.subscriber.undeclare()
        self.server.stop()
        self.session.close()


def main(cfg: Config, host: str, port: int, tune: bool = False) -> int:
    """Serve the rig until SIGINT or SIGTERM; returns the exit code (module docstring)."""

    def describe(view: View) -> str:
        count = len(view.tuning.values)
        how = "tunable" if tune else "read-only (--tune to tune)"
        return (
            f"rig {cfg.bus.rig!r}, serving {view.url} (Foxglove: Open connection → "
            f"Foxglove WebSocket; layout docs/foxglove_layout.json), {count} controller "
            f"settings as parameters, {how}"
        )

    return serve("view", lambda: View(cfg, host, port, tune), describe)


def layout(rig: str) -> str:
    """The Foxglove layout (JSON) of ``rig``'s view: the 3D scene; sway and force plots;
    the parameters and the latest event. ``docs/foxglove_layout.json`` is ``layout("demo")``."""
    prefix = f"antisway/{rig}/"

    def series(path: str, label: str) -> fl.PlotSeries:
        return fl.PlotSeries(value=prefix + path, label=label, timestamp_method="receiveTime")

    scene = fl.ThreeDeePanel(
        title="rig",
        config=fl.ThreeDeeConfig(
            fixed_frame="world",
            follow_tf="world",
            camera_state=fl.ThreeDeeCameraState(distance=3.0, phi=60.0, theta_offset=45.0),
            topics={prefix + "scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        ),
    )
    sway = fl.PlotPanel(
        title="sway: sphere offset from the pivot, m (the sim's truth, the controller's estimate)",
        config=fl.PlotConfig(
            paths=[
                series(f"{topic}.x[{i}]", f"{name} {topic}")
                for topic in ("truth", "estimate")
                for i, name in zip(range(NX)[SWAY], ("x_AB", "y_AB"), strict=True)
            ]
        ),
    )
    force = fl.PlotPanel(
        title="force command, N",
        config=fl.PlotConfig(
            paths=[series(f"cmd.u[{i}]", f"u_{axis}") for i, axis in enumerate("xyz")]
        ),
    )
    events = fl.TablePanel(title="events", config=fl.TableConfig(topic_path=prefix + "events"))

    def split(direction: str, *items: tuple[float, Any]) -> fl.SplitContainer:
        return fl.SplitContainer(
            direction=direction,
            items=[fl.SplitItem(proportion=p, content=c) for p, c in items],
        )

    content = split(
        "row",
        (2.0, scene),
        (1.5, split("column", (1.0, sway), (1.0, force))),
        (1.0, split("column", (2.0, fl.ParametersPanel(title="tuning")), (1.0, events))),
    )
    return json.dumps(json.loads(fl.Layout(content=content).to_json()), indent=2) + "\n"
