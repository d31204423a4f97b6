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

Nothing is lost to a crash beyond the last moments: messages go into zstd chunks of at
most :data:`CHUNK_SIZE_BYTES` (uncompressed), and the open chunk is finished and flushed
to the file every :data:`FLUSH_PERIOD_S`. A recorder killed with SIGKILL leaves a file
without its summary and footer, whose tail may be half a record: every chunk before it
is whole. The reference reader reads such a file linearly (``mcap``'s
``NonSeekingReader``, up to its ``EndOfFile`` at the cut), and so does
:func:`read_recording` (``Recording.complete`` is then False); ``make_reader`` on the
file, which seeks to the footer first, does not.

    with Recorder(path, cfg) as rec:            # thread-safe: call add() from callbacks
        rec.add("antisway/demo/state", payload)
    recording = read_recording(path)            # decoded messages per topic
"""

from __future__ import annotations

import io
import json
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
from foxglove.mcap import MCAPWriteOptions
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import MAGIC_SIZE, StreamReader

from antisway.config import Config, config_from_dict, dump_yaml
from antisway.messages import TOPICS, MessageError, decode
from antisway.scene import RigChannels

#: Target uncompressed size of one chunk, bytes (the SDK's default is 1 MiB: minutes of a
#: rig's telemetry that a SIGKILL would lose).
CHUNK_SIZE_BYTES = 64 * 1024
#: The open chunk is finished and written to the file at least this often, s: a SIGKILL
#: loses at most the messages of this last period.
FLUSH_PERIOD_S = 0.5

#: Every record starts with its opcode (u8) and its length (u64, little-endian).
_RECORD_PREFIX = struct.Struct("<BQ")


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
        self._writer = foxglove.open_mcap(
            path,
            allow_overwrite=True,
            context=self._context,
            # one compression thread: the recorder shares its cores with the control loop
            writer_options=MCAPWriteOptions(chunk_size=CHUNK_SIZE_BYTES, compression_threads=0),
        )
        self._writer.write_metadata("config", {"yaml": dump_yaml(cfg)})
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)
        self._channels = RigChannels(self._context, cfg)
        self._closed = False
        self._writer.flush()  # the header and the metadata are on disk before any message
        self._closing = threading.Event()
        self._flusher = threading.Thread(target=self._flush_periodically, name="mcap-flush")
        self._flusher.start()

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

    def _flush_periodically(self) -> None:
        """Finish the open chunk and write it out every :data:`FLUSH_PERIOD_S` until closed."""
        while not self._closing.wait(FLUSH_PERIOD_S):
            with self._lock:
                if not self._closed:
                    self._writer.flush()

    def close(self) -> None:
        """Finish the file: its last chunk, summary and footer (idempotent)."""
        self._closing.set()
        self._flusher.join()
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
        complete: the file ends with its footer; False for a recorder that was killed
            (the messages are those of every chunk it had written).
    """

    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    undecodable: dict[str, int] = field(default_factory=dict)
    complete: bool = True

    @property
    def config(self) -> Config:
        """The rig's config, from the ``config`` metadata."""
        return self.metadata["config"]


def read_recording(path: str | Path) -> Recording:
    """Read the MCAP file ``path`` written by :class:`Recorder`, also one whose recorder
    was killed (read up to the cut: ``complete`` False). Raises ValueError for a file that
    is not one (naming it)."""
    out = Recording(complete=False)
    try:
        data = Path(path).read_bytes()
        whole = io.BytesIO(memoryview(data)[: _whole_records(data)])
        _read_records(StreamReader(whole), out, str(path))
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e.strerror or e}") from None
    except Exception as e:  # mcap raises its own types for a file that is not MCAP
        raise ValueError(f"{path}: not an antisway MCAP recording: {e}") from None
    if "config" not in out.metadata:
        raise ValueError(f"{path}: no config metadata: not written by antisway")
    for messages in out.messages.values():
        messages.sort(key=lambda m: m[0])  # log-time order (stable: a chunk's order kept)
    return out


def _whole_records(data: bytes) -> int:
    """The length, bytes, of the prefix of the MCAP file ``data`` that is whole records:
    all of it for a complete file; a killed recorder's may end in part of a record, which
    the stream reader would misread (a short read is not its end of file)."""
    offset = MAGIC_SIZE
    while offset + _RECORD_PREFIX.size <= len(data):
        opcode, length = _RECORD_PREFIX.unpack_from(data, offset)
        end = offset + _RECORD_PREFIX.size + length
        if end > len(data):
            break
        if opcode == Opcode.FOOTER:
            return len(data)  # the footer and the closing magic
        offset = end
    return offset


def _read_records(reader: StreamReader, out: Recording, where: str) -> None:
    """One pass over the file's records into ``out``, in file order, to the footer
    (``out.complete`` set) or to the end of a killed recorder's file."""
    import yaml

    channels: dict[int, str] = {}  # channel id → topic name (``state``, ...)
    try:
        for record in reader.records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic.rsplit("/", 1)[-1]
            elif isinstance(record, Message):
                _add_message(out, channels[record.channel_id], record)
            elif isinstance(record, Metadata):
                if record.name == "config":
                    data = yaml.safe_load(record.metadata["yaml"])
                    out.metadata["config"] = config_from_dict(data, f"{where}: config metadata")
                elif "json" in record.metadata:
                    out.metadata[record.name] = json.loads(record.metadata["json"])
            elif isinstance(record, Footer):
                out.complete = True
    except EndOfFile:
        pass


def _add_message(out: Recording, topic: str, message: Message) -> None:
    """Decode one recorded payload of ``topic`` into ``out`` (the scene's is not ours)."""
    kind = TOPICS.get(topic)
    if kind is None:
        return
    try:
        msg = decode(kind, message.data)
    except MessageError:
        out.undecodable[topic] = out.undecodable.get(topic, 0) + 1
        return
    out.messages.setdefault(topic, []).append((message.log_time, msg))
