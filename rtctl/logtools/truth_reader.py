"""Crash-tolerant, batched reader of the emulator's truth log (MCAP channel ``/truth``).

``rtctl.recording.truth_format.read_truth`` goes through ``mcap.reader`` (needs an intact file)
and a Python object per message. A 10-minute 2 kHz session holds ~10 million truth records, so this
reader works a chunk at a time with numpy:

* top-level records are walked by (opcode, length), each checked to be whole before it is
  parsed; the walk stops at the first missing, cut or corrupt record (chunk CRCs are
  verified), so a file cut by a crash yields every complete chunk before the cut;
* a chunk whose records are all messages of one size (what ``plant_sim.mcap_bulk`` writes)
  is viewed as one structured array; any other chunk is walked record by record;
* payloads in the code's own fixed wire layout are decoded with one ``frombuffer``; anything
  else goes through the protobuf runtime, mapping fields by name.

Every failure is a ``LogError`` naming the file.
"""

from __future__ import annotations

import struct
from io import BytesIO
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream

from rtctl.recording.codec import RecordCodec, decode_generic
from rtctl.recording.scan import MCAP_MAGIC, LogError, check_mcap_file
from rtctl.recording.schema import message_class_from_fds
from rtctl.recording.truth_format import (
    TRUTH_DTYPE,
    TRUTH_MESSAGE,
    TRUTH_TOPIC,
    fill_missing_fields,
)

__all__ = ["TruthRead", "read_truth_log"]

_HEAD = struct.Struct("<BQ")          # opcode, record length
_MSG_HEAD = struct.Struct("<HIQQ")    # channel id, sequence, log_time, publish_time
_MSG_HEAD_BYTES = _MSG_HEAD.size      # 22


class TruthRead(NamedTuple):
    """What the readable part of a truth log holds.

    Attributes:
        records: ``TRUTH_DTYPE`` array, file order.
        meta: ``{metadata name: {key: value}}`` (``config``, ``plant_sim``).
        complete: footer and closing magic were read.
        size_bytes: file size [B].
        readable_bytes: offset just past the last whole record [B].
        error: why reading stopped early ('' for a complete file).
    """

    records: np.ndarray
    meta: dict[str, dict[str, str]]
    complete: bool
    size_bytes: int
    readable_bytes: int
    error: str


class _Decoder:
    """Turns the payloads of one channel into ``TRUTH_DTYPE`` rows."""

    def __init__(self, path: Path, codec: RecordCodec, schema: Schema) -> None:
        self.path, self.codec = path, codec
        self.native = schema.data == codec.schema_data and codec.wire_dtype is not None
        self.message_class = None
        if not self.native:
            try:
                self.message_class = message_class_from_fds(schema.data, schema.name)
            except Exception as exc:  # noqa: BLE001 - a broken schema is a file problem
                raise LogError(f"{path}: schema {schema.name!r} is unreadable: {exc}") from exc

    def rows(self, payloads: np.ndarray | list[bytes]) -> np.ndarray:
        """Decode a (n, size) uint8 array of equal-size payloads or a list of payloads."""
        if isinstance(payloads, np.ndarray):
            if self.native and payloads.shape[1] == self.codec.wire_dtype.itemsize:
                fast = _decode_wire(self.codec, payloads)
                if fast is not None:
                    return fast
            payloads = [row.tobytes() for row in payloads]
        try:
            if self.native:
                return self.codec.decode(payloads)
            return fill_missing_fields(*decode_generic(payloads, self.message_class, TRUTH_DTYPE))
        except Exception as exc:  # noqa: BLE001 - protobuf DecodeError and friends
            raise LogError(f"{self.path}: {TRUTH_TOPIC} messages do not decode: {exc}") from exc


def _decode_wire(codec: RecordCodec, payloads: np.ndarray) -> np.ndarray | None:
    """One-copy decode of payloads in the codec's fixed layout; None if a tag differs."""
    wire = np.ascontiguousarray(payloads).view(codec.wire_dtype).ravel()
    template = np.frombuffer(codec.encode(np.zeros(1, codec.dtype))[0], codec.wire_dtype)
    for name in codec.wire_dtype.names:
        if name not in codec.dtype.names and not np.array_equal(
                wire[name], np.broadcast_to(template[name], wire[name].shape)):
            return None
    out = np.empty(wire.size, dtype=codec.dtype)
    for name in codec.dtype.names:
        out[name] = wire[name]
    return out


class _Collector:
    """Routes schemas, channels, metadata and messages of one scan."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.codec = RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE)
        self.schemas: dict[int, Schema] = {}
        self.decoders: dict[int, _Decoder] = {}
        self.topics: list[str] = []
        self.meta: dict[str, dict[str, str]] = {}
        self.parts: list[np.ndarray] = []

    def schema(self, rec: Schema) -> None:
        self.schemas.setdefault(rec.id, rec)

    def channel(self, rec: Channel) -> None:
        if rec.topic not in self.topics:
            self.topics.append(rec.topic)
        if rec.topic != TRUTH_TOPIC or rec.id in self.decoders:
            return
        schema = self.schemas.get(rec.schema_id)
        if schema is None or schema.encoding != "protobuf" or rec.message_encoding != "protobuf":
            raise LogError(f"{self.path}: channel {TRUTH_TOPIC} is not protobuf "
                           f"{self.codec.full_name}")
        if schema.name != self.codec.full_name:
            raise LogError(f"{self.path}: channel {TRUTH_TOPIC} carries {schema.name!r}, "
                           f"expected {self.codec.full_name!r} (not a plant_sim truth log?)")
        self.decoders[rec.id] = _Decoder(self.path, self.codec, schema)

    def messages(self, channel_id: int, payloads: np.ndarray | list[bytes]) -> None:
        decoder = self.decoders.get(channel_id)
        if decoder is not None and len(payloads):
            self.parts.append(decoder.rows(payloads))

    def records(self) -> np.ndarray:
        return np.concatenate(self.parts) if self.parts else np.empty(0, TRUTH_DTYPE)


def _parse(cls, body: bytes):
    return cls.read(ReadDataStream(BytesIO(body)))


def _uniform_messages(data: bytes) -> tuple[np.ndarray, np.ndarray] | None:
    """(channel ids, (n, size) payloads) if ``data`` is only messages of one size."""
    if len(data) < _HEAD.size + _MSG_HEAD_BYTES:
        return None
    opcode, length = _HEAD.unpack_from(data, 0)
    stride = _HEAD.size + length
    if opcode != Opcode.MESSAGE or length < _MSG_HEAD_BYTES or len(data) % stride:
        return None
    size = length - _MSG_HEAD_BYTES
    rec = np.frombuffer(data, dtype=np.dtype([
        ("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"),
        ("pub", "<u8"), ("data", "u1", (size,))]))
    if not (np.all(rec["op"] == Opcode.MESSAGE) and np.all(rec["len"] == length)):
        return None
    return rec["ch"], rec["data"]


def _walk_chunk(data: bytes, out: _Collector) -> None:
    """Record-by-record walk of a chunk's records (mixed channels or sizes)."""
    pos, pending, pending_ch = 0, [], -1
    while pos < len(data):
        opcode, length = _HEAD.unpack_from(data, pos)
        body = data[pos + _HEAD.size: pos + _HEAD.size + length]
        if len(body) != length:
            raise ValueError(f"chunk record at {pos} runs past the chunk")
        pos += _HEAD.size + length
        if opcode == Opcode.MESSAGE:
            channel_id = _MSG_HEAD.unpack_from(body, 0)[0]
            if channel_id != pending_ch:
                out.messages(pending_ch, pending)
                pending, pending_ch = [], channel_id
            pending.append(body[_MSG_HEAD_BYTES:])
        elif opcode == Opcode.SCHEMA:
            out.schema(_parse(Schema, body))
        elif opcode == Opcode.CHANNEL:
            out.channel(_parse(Channel, body))
    out.messages(pending_ch, pending)


def _chunk(body: bytes, out: _Collector) -> None:
    stream, length = get_chunk_data_stream(_parse(Chunk, body), validate_crc=True)
    data = stream.read(length)
    uniform = _uniform_messages(data)
    if uniform is None:
        _walk_chunk(data, out)
        return
    channels, payloads = uniform
    for channel_id in np.unique(channels):
        out.messages(int(channel_id), payloads[channels == channel_id])


def _record(opcode: int, body: bytes, out: _Collector) -> None:
    if opcode == Opcode.CHUNK:
        _chunk(body, out)
    elif opcode == Opcode.SCHEMA:
        out.schema(_parse(Schema, body))
    elif opcode == Opcode.CHANNEL:
        out.channel(_parse(Channel, body))
    elif opcode == Opcode.METADATA:
        rec = _parse(Metadata, body)
        out.meta[rec.name] = dict(rec.metadata)
    elif opcode == Opcode.MESSAGE:
        channel_id = _MSG_HEAD.unpack_from(body, 0)[0]
        out.messages(channel_id, [body[_MSG_HEAD_BYTES:]])


def _scan(path: Path, size: int, out: _Collector) -> tuple[bool, int, str]:
    """Walk the top-level records; returns (complete, readable bytes, error)."""
    in_summary = False
    with open(path, "rb") as f:
        f.seek(len(MCAP_MAGIC))
        good = len(MCAP_MAGIC)
        while True:
            head = f.read(_HEAD.size)
            if len(head) < _HEAD.size:
                return False, good, f"cut off at byte {good} (no footer)"
            opcode, length = _HEAD.unpack(head)
            if good + _HEAD.size + length > size:
                return False, good, f"record at byte {good} cut short (opcode {opcode:#x})"
            body = f.read(length)
            if opcode == Opcode.DATA_END:
                in_summary = True   # the summary repeats schemas and channels
            try:
                if not in_summary or opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    _record(opcode, body, out)
            except LogError:
                raise
            except Exception as exc:  # noqa: BLE001 - any parse failure ends the readable part
                return False, good, f"corrupt record at byte {good}: {type(exc).__name__}: {exc}"
            good += _HEAD.size + length
            if opcode == Opcode.FOOTER:
                if f.read(len(MCAP_MAGIC)) == MCAP_MAGIC:
                    return True, good + len(MCAP_MAGIC), ""
                return False, good, "footer not followed by MCAP magic"


def read_truth_log(path: str | Path) -> TruthRead:
    """Read every readable ``/truth`` record of ``path``.

    Raises ``LogError`` for a missing, empty, non-MCAP file, one without a ``/truth`` channel
    in its readable part, or undecodable truth messages.
    """
    path = Path(path)
    size = check_mcap_file(path)
    out = _Collector(path)
    try:
        complete, good, error = _scan(path, size, out)
    except OSError as exc:
        raise LogError(f"{path}: read failed: {exc.strerror or exc}") from exc
    if not out.decoders:
        found = ", ".join(out.topics) or "none"
        why = f" ({error})" if error else ""
        raise LogError(f"{path}: no {TRUTH_TOPIC} channel in the readable part "
                       f"(topics: {found}){why}; not a truth log")
    return TruthRead(out.records(), out.meta, complete, size, good, error)
