"""A small MCAP writer for fixed-size messages, one chunk per batch, built with numpy.

`mcap.writer.Writer.add_message` costs ~3–8 µs a message in Python; the truth log writes
`substeps` messages per control period, which would dominate a lockstep period. Here every
message of a batch has the same size (`rtctl.recording.codec.RecordCodec` encodes a
string-free dtype to a fixed wire layout), so the batch's Message records and its MessageIndex
are each one numpy structured array → bytes, and the rest of the file (header, schema,
channel, metadata, chunk, chunk index, statistics, summary offsets, footer) is written with
`mcap.records`, exactly as the MCAP spec lays it out. CRCs: chunk CRCs are computed; the data
section and summary CRCs are written as 0 ("not computed", allowed by the spec).
Readers: `mcap.reader.make_reader` (indexed and streaming), Foxglove, `rerun file.mcap`.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import lz4.frame
import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
_MESSAGE_HEAD = 2 + 4 + 8 + 8   # channel_id, sequence, log_time, publish_time
#: A Message record up to its data: opcode, record length, channel_id, sequence, log_time,
#: publish_time (MCAP spec, little-endian).
MESSAGE_HEADER = (("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"),
                  ("pub", "<u8"))


def message_dtype(payload: np.dtype) -> np.dtype:
    """Whole Message records with a fixed-size payload: MESSAGE_HEADER fields + "data"."""
    return np.dtype([*MESSAGE_HEADER, ("data", payload)])


def fill_message_header(rec: np.ndarray, channel_id: int) -> None:
    """Set the constant fields (opcode, length, channel) of message_dtype records."""
    rec["op"] = Opcode.MESSAGE
    rec["len"] = _MESSAGE_HEAD + rec.dtype["data"].itemsize
    rec["ch"] = channel_id


class BulkMcapWriter:
    """Sequential MCAP file writer: schemas/channels/metadata first, then batches."""

    def __init__(self, path: str | Path, *, profile: str = "", library: str = "plant_sim",
                 compression: str = "lz4") -> None:
        if compression not in ("lz4", "none"):
            raise ValueError("compression must be 'lz4' or 'none'")
        self.path = Path(path)
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed by finish()
        self._compression = compression
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._t_start, self._t_end, self._n_messages = 0, 0, 0
        self._size = 0
        self._f.write(MAGIC)
        self._write_record(Header(profile=profile, library=library))

    def _write_record(self, record) -> int:
        """Write one mcap.records record at the current position; returns its length."""
        rb = RecordBuilder()
        record.write(rb)
        data = rb.end()
        self._f.write(data)
        return len(data)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._write_record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, metadata=metadata or {},
                          schema_id=schema_id)
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._write_record(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._f.tell()
        length = self._write_record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def write_batch(self, channel_id: int, log_time_ns: np.ndarray, sequence: np.ndarray,
                    payloads: np.ndarray) -> None:
        """One chunk holding len(payloads) messages; payloads: (n, size) uint8, sorted times.

        publish_time = log_time. Message record: opcode, length, channel, sequence, log_time,
        publish_time, data (MCAP spec, little-endian).
        """
        n, size = payloads.shape
        if n == 0:
            return
        log = np.asarray(log_time_ns, dtype="<u8")
        rec = np.empty(n, dtype=message_dtype(np.dtype(("u1", (size,)))))
        fill_message_header(rec, channel_id)
        rec["seq"] = np.asarray(sequence, dtype=np.int64) & 0xFFFF_FFFF
        rec["log"] = log
        rec["pub"] = log
        rec["data"] = payloads
        self.write_messages(channel_id, rec)

    def write_messages(self, channel_id: int, rec: np.ndarray) -> None:
        """One chunk of whole Message records (`message_dtype`, every field set, the channel's
        id in "ch"): the records' bytes are the chunk's data as they are."""
        n = rec.size
        if n == 0:
            return
        chunk_data = rec.tobytes()
        log = rec["log"]
        t0, t1 = int(log.min()), int(log.max())
        compressed = lz4.frame.compress(chunk_data) if self._compression == "lz4" else chunk_data
        chunk = Chunk(compression="lz4" if self._compression == "lz4" else "",
                      data=compressed, message_start_time=t0, message_end_time=t1,
                      uncompressed_crc=zlib.crc32(chunk_data), uncompressed_size=len(chunk_data))
        chunk_start = self._f.tell()
        chunk_length = self._write_record(chunk)
        index_start = self._f.tell()
        idx = np.empty(n, dtype=np.dtype([("t", "<u8"), ("off", "<u8")]))
        idx["t"] = log
        idx["off"] = np.arange(n, dtype=np.uint64) * np.uint64(rec.dtype.itemsize)
        body = idx.tobytes()
        head = np.zeros(1, dtype=np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"),
                                           ("n", "<u4")]))
        head["op"], head["len"], head["ch"], head["n"] = (Opcode.MESSAGE_INDEX,
                                                          2 + 4 + len(body), channel_id,
                                                          len(body))
        self._f.write(head.tobytes() + body)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets={channel_id: index_start},
            message_index_length=self._f.tell() - index_start, compression=chunk.compression,
            compressed_size=len(compressed), uncompressed_size=len(chunk_data)))
        if self._n_messages == 0:
            self._t_start = t0
        self._t_start, self._t_end = min(self._t_start, t0), max(self._t_end, t1)
        self._n_messages += n
        self._counts[channel_id] += n

    def tell(self) -> int:
        """Bytes written so far (the file position; the file's size once finished)."""
        return self._size if self._f.closed else self._f.tell()

    def flush(self) -> None:
        """Push written chunks to the OS (they survive a crash of this process)."""
        self._f.flush()

    def finish(self) -> None:
        """Data end, summary (schemas, channels, statistics, chunk and metadata indexes),
        summary offsets, footer, magic; closes the file."""
        if self._f.closed:
            return
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._f.tell()
        offsets = []
        stats = Statistics(
            attachment_count=0, channel_count=len(self._channels),
            channel_message_counts=dict(self._counts), chunk_count=len(self._chunk_indexes),
            message_count=self._n_messages, message_end_time=self._t_end,
            message_start_time=self._t_start, metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas))
        groups = ((Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels),
                  (Opcode.STATISTICS, [stats]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.METADATA_INDEX, self._metadata_indexes))
        for opcode, records in groups:
            if not records:
                continue
            start = self._f.tell()
            for r in records:
                self._write_record(r)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=start,
                                         group_length=self._f.tell() - start))
        summary_offset_start = self._f.tell()
        for o in offsets:
            self._write_record(o)
        self._write_record(Footer(summary_start=summary_start,
                                  summary_offset_start=summary_offset_start, summary_crc=0))
        self._f.write(MAGIC)
        self._size = self._f.tell()
        self._f.close()
