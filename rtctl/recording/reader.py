"""Read rtctl MCAP logs back into ``CYCLE_DTYPE`` arrays.

``read_cycles(path)`` returns ``CycleLog(cycles, meta, events, complete)``:

* ``cycles`` - ``CYCLE_DTYPE`` array in file (= push) order;
* ``meta`` - ``{metadata name: {key: value}}`` (``config``, ``session``), plus ``reader`` with
  notes such as ``missing_fields`` when the file's layout is older than the code's;
* ``events`` - list of ``Event``;
* ``complete`` - False when the file was cut short (crash, SIGKILL, full disk): everything
  up to the last complete chunk is returned.

Every failure is a ``LogError`` naming the file and the problem (missing, empty, not MCAP,
an MCAP without an rtctl ``/cycle`` channel, undecodable messages), never a bare traceback.
Decoding maps fields by name from the schema stored in the file, so logs written before a
field was added still read (the new field reads as 0).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

from rtctl.recording.codec import RecordCodec, decode_generic
from rtctl.recording.record import CYCLE_DTYPE, Event, events_from_array
from rtctl.recording.scan import LogError, ScanState, check_mcap_file, scan_records
from rtctl.recording.schema import message_class_from_fds
from rtctl.recording.writer import (
    CYCLE_TOPIC,
    EVENT_TOPIC,
    cycle_codec,
    event_codec,
    segment_path,
)

__all__ = [
    "CycleLog",
    "LogError",
    "read_attachments",
    "read_cycles",
    "read_session",
    "session_paths",
    "CONTROLLER_LOG",
    "TRUTH_LOG",
]

#: File names in a session folder (what `rtctl sim` writes, what `rtctl inspect DIR` opens):
#: the controller's recording and the emulator's truth log.
CONTROLLER_LOG = "controller.mcap"
TRUTH_LOG = "truth.mcap"

_DECODE_BATCH = 50_000  # messages decoded at a time (bounds the bytes held in lists)


class CycleLog(NamedTuple):
    """What a log holds; unpacks as ``cycles, meta, events, complete``."""

    cycles: np.ndarray
    meta: dict[str, dict[str, str]]
    events: list[Event]
    complete: bool


class _Topic:
    """Accumulates one topic's messages and decodes them in batches."""

    def __init__(self, path: Path, topic: str, codec: RecordCodec) -> None:
        self.path, self.topic, self.codec = path, topic, codec
        self.channel_ids: set[int] = set()
        self.decoders: dict[int, object] = {}
        self.pending: list[bytes] = []
        self.pending_channel = 0
        self.parts: list[np.ndarray] = []
        self.missing: set[str] = set()

    def add_channel(self, channel: Channel, schema: Schema | None) -> None:
        if (
            schema is None
            or schema.encoding != "protobuf"
            or channel.message_encoding != "protobuf"
        ):
            enc = schema.encoding if schema else "none"
            raise LogError(
                f"{self.path}: channel {self.topic} has schema encoding {enc!r} and message "
                f"encoding {channel.message_encoding!r}; expected protobuf {self.codec.full_name}"
            )
        if schema.name != self.codec.full_name:
            raise LogError(
                f"{self.path}: channel {self.topic} carries {schema.name!r}, "
                f"expected {self.codec.full_name!r} (not an rtctl log?)"
            )
        self.channel_ids.add(channel.id)
        if schema.data == self.codec.schema_data:
            self.decoders[channel.id] = self.codec.decode
        else:
            self.decoders[channel.id] = self._foreign_decoder(schema)

    def _foreign_decoder(self, schema: Schema):
        try:
            cls = message_class_from_fds(schema.data, schema.name)
        except Exception as exc:  # noqa: BLE001 - a broken schema is a file problem
            raise LogError(f"{self.path}: schema {schema.name!r} is unreadable: {exc}") from exc

        def decode(datas: list[bytes]) -> np.ndarray:
            arr, missing = decode_generic(datas, cls, self.codec.dtype)
            self.missing.update(missing)
            return arr

        return decode

    def add(self, msg: Message) -> None:
        if msg.channel_id != self.pending_channel or len(self.pending) >= _DECODE_BATCH:
            self.decode_pending()
            self.pending_channel = msg.channel_id
        self.pending.append(msg.data)

    def decode_pending(self) -> None:
        if not self.pending:
            return
        try:
            self.parts.append(self.decoders[self.pending_channel](self.pending))
        except LogError:
            raise
        except Exception as exc:  # noqa: BLE001 - protobuf DecodeError and friends
            raise LogError(f"{self.path}: {self.topic} messages do not decode: {exc}") from exc
        self.pending = []

    def result(self) -> np.ndarray:
        self.decode_pending()
        if not self.parts:
            return np.empty(0, dtype=self.codec.dtype)
        return np.concatenate(self.parts)


def _collect(path: Path, state: ScanState) -> tuple[_Topic, _Topic, dict, list[str]]:
    """Scan ``path`` once, routing records to the two topics and the metadata dict."""
    cycles, events = (
        _Topic(path, CYCLE_TOPIC, cycle_codec()),
        _Topic(path, EVENT_TOPIC, event_codec()),
    )
    by_topic = {CYCLE_TOPIC: cycles, EVENT_TOPIC: events}
    schemas: dict[int, Schema] = {}
    routes: dict[int, _Topic | None] = {}
    meta: dict[str, dict[str, str]] = {}
    topics: list[str] = []
    for i, record in enumerate(scan_records(path, state)):
        if isinstance(record, Message):
            target = routes.get(record.channel_id)
            if target is not None:
                target.add(record)
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            if record.id in routes:
                continue  # channels repeat in every chunk and in the summary
            topics.append(record.topic)
            routes[record.id] = by_topic.get(record.topic)
            if routes[record.id] is not None:
                routes[record.id].add_channel(record, schemas.get(record.schema_id))
        elif isinstance(record, Metadata):
            meta[record.name] = dict(record.metadata)
        elif i == 0 and not isinstance(record, Header):
            raise LogError(f"{path}: MCAP magic present but no header record")
    return cycles, events, meta, topics


def read_cycles(path: str | Path) -> CycleLog:
    """Read one MCAP file written by the recorder (or by ``recover``).

    Raises ``LogError`` for a missing, empty, non-MCAP, foreign or undecodable file.
    """
    path = Path(path)
    state = ScanState(size_bytes=check_mcap_file(path))
    try:
        cycles, events, meta, topics = _collect(path, state)
    except OSError as exc:
        raise LogError(f"{path}: read failed: {exc.strerror or exc}") from exc
    if not cycles.channel_ids:
        if not topics and not state.complete:
            raise LogError(f"{path}: cut off before the first complete chunk ({state.error})")
        found = ", ".join(topics) or "none"
        raise LogError(f"{path}: no {CYCLE_TOPIC} channel (topics: {found}); not an rtctl log")
    cycle_arr, event_arr = cycles.result(), events.result()
    notes = {"scan_error": state.error, "bytes_readable": str(state.good_bytes)}
    if cycles.missing:
        notes["missing_fields"] = ",".join(sorted(cycles.missing))
    meta["reader"] = notes
    return CycleLog(cycle_arr, meta, events_from_array(event_arr), state.complete)


def session_paths(path: str | Path) -> list[Path]:
    """Existing files of one recording: ``path`` and its rotation segments, in order."""
    out = []
    while segment_path(Path(path), len(out)).exists():
        out.append(segment_path(Path(path), len(out)))
    return out


def read_session(path: str | Path) -> CycleLog:
    """Read a rotated recording (``run.mcap``, ``run-0001.mcap``, ...) as one log.

    ``complete`` is True only if every segment is complete; ``meta`` is the first segment's.
    """
    paths = session_paths(path)
    if not paths:
        raise LogError(f"{path}: no such file")
    logs = [read_cycles(p) for p in paths]
    cycles = np.concatenate([log.cycles for log in logs]) if logs else np.empty(0, CYCLE_DTYPE)
    events = [e for log in logs for e in log.events]
    meta = dict(logs[0].meta)
    meta["reader"] = {**meta["reader"], "segments": str(len(paths))}
    return CycleLog(cycles, meta, events, all(log.complete for log in logs))


def read_attachments(path: str | Path) -> dict[str, tuple[str, bytes]]:
    """Attachments of one file as ``{name: (media_type, data)}`` (readable part only)."""
    path = Path(path)
    state = ScanState(size_bytes=check_mcap_file(path))
    try:
        return {
            rec.name: (rec.media_type, rec.data)
            for rec in scan_records(path, state)
            if isinstance(rec, Attachment)
        }
    except OSError as exc:
        raise LogError(f"{path}: read failed: {exc.strerror or exc}") from exc
