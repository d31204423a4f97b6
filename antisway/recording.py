"""MCAP recordings of a rig's bus traffic, and reading them back.

A recording is what :class:`antisway.scene.RigChannels` logs, written by the Foxglove
SDK's MCAP sink: one JSON channel per topic (``antisway/<rig>/<topic>``) with the topic's
JSON schema, payloads exactly as they arrived, plus the typed ``foxglove.SceneUpdate``
channel ``antisway/<rig>/scene`` — the very channels the live view
(:mod:`antisway.view`) serves, so a run replayed in Foxglove looks as it did live. Log
time (and publish time, which the SDK sets equal) is the receive time
(``time.time_ns()``). Metadata records carry the effective config (``config``:
``{"yaml": ...}``), and for runs the scenario and run facts (``scenario``, ``run``:
``{"json": ...}``).

    with Recorder(path, cfg) as rec:            # thread-safe: call add() from callbacks
        rec.add("antisway/demo/state", payload)
    recording = read_recording(path)            # decoded messages per topic
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
from mcap.reader import make_reader

from antisway.config import Config, config_from_dict, dump_yaml
from antisway.messages import TOPICS, MessageError, decode
from antisway.scene import RigChannels


class Recorder:
    """Writes one MCAP file; :meth:`add` is thread-safe. Use as a context manager.

    Args:
        path: the .mcap file to write (replaced if it exists).
        cfg: the rig's config (its plant draws the scene; stored as metadata).
        metadata: extra metadata records, name → JSON-able data (stored as ``{"json": ...}``).

    Raises OSError when the file cannot be written.
    """

    def __init__(self, path: str | Path, cfg: Config, metadata: dict[str, Any] | None = None):
        self.count = 0
        self._lock = threading.Lock()
        self._context = foxglove.Context()
        self._writer = foxglove.open_mcap(path, allow_overwrite=True, context=self._context)
        self._writer.write_metadata("config", {"yaml": dump_yaml(cfg)})
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)
        self._channels = RigChannels(self._context, cfg)
        self._closed = False

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_metadata(self, name: str, data: Any) -> None:
        """A metadata record ``name`` holding ``{"json": json.dumps(data)}``."""
        with self._lock:
            self._writer.write_metadata(name, {"json": json.dumps(data)})

    def add(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        """Record ``payload`` received on ``key`` (now, unless ``log_time_ns`` is given)."""
        log_time = time.time_ns() if log_time_ns is None else log_time_ns
        with self._lock:
            if self._closed:
                return
            self._channels.add(key, payload, log_time)
            self.count += 1

    def close(self) -> None:
        """Finish the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.close()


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
