"""Batch protobuf encode/decode of numpy records, derived from the dtype.

Because ``schema.py`` maps numeric fields to fixed-width protobuf scalars, a record whose
dtype has no string fields always serializes to the same bytes layout::

    [tag1][value1][tag2][value2]...[tagk][len][v0 v1 ... vn-1]...

(every field present, including zeros; packed repeated fields carry a length prefix). That
layout is itself a numpy structured dtype (``wire_dtype``), so encoding a batch is one numpy
copy per field plus slicing, and decoding a batch of such messages is one ``frombuffer``;
~100x faster than building protobuf objects. Any message that does not match the layout
(another encoder omitting zero fields, an older or newer schema) goes through the protobuf
runtime instead (``decode_generic``); both produce identical values.
"""

from __future__ import annotations

import numpy as np

from rtctl.recording.schema import (
    PROTO_PACKAGE,
    ProtoField,
    file_descriptor_set_bytes,
    message_class_from_fds,
    proto_fields,
)


def varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer."""
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _wire_layout(fields: list[ProtoField]) -> tuple[np.dtype, dict[str, bytes]] | None:
    """Fixed wire layout as a dtype plus each tag field's constant bytes; None if impossible."""
    if any(pf.wire_value_bytes == 0 for pf in fields):
        return None
    layout: list[tuple] = []
    tags: dict[str, bytes] = {}
    for pf in fields:
        if pf.repeated:
            prefix = varint(pf.number << 3 | 2) + varint(pf.count * pf.wire_value_bytes)
        else:
            prefix = varint(pf.number << 3 | pf.wire_type)
        tag_name = f"_tag{pf.number}"
        tags[tag_name] = prefix
        layout.append((tag_name, "u1", (len(prefix),)))
        layout.append(
            (pf.name, pf.wire_dtype, (pf.count,)) if pf.repeated else (pf.name, pf.wire_dtype)
        )
    return np.dtype(layout), tags


class RecordCodec:
    """Encoder/decoder for one record dtype as protobuf message ``rtctl.<message_name>``.

    Attributes:
        dtype: the numpy record dtype.
        full_name: protobuf full name, e.g. ``rtctl.CycleRecord`` (the MCAP schema name).
        schema_data: serialized ``FileDescriptorSet`` (the MCAP schema data).
        message_class: generated protobuf class.
        wire_dtype: fixed wire layout, or None when the dtype has strings (generic path only).
    """

    def __init__(self, dtype: np.dtype, message_name: str) -> None:
        """Derive schema, message class and wire layout from ``dtype``."""
        self.dtype = np.dtype(dtype)
        self.full_name = f"{PROTO_PACKAGE}.{message_name}"
        self.fields = proto_fields(self.dtype)
        self.schema_data = file_descriptor_set_bytes(self.dtype, message_name)
        self.message_class = message_class_from_fds(self.schema_data, self.full_name)
        layout = _wire_layout(self.fields)
        self.wire_dtype, self._tags = layout if layout else (None, {})

    def wire_template(self, n: int = 1) -> np.ndarray:
        """``n`` wire records (``wire_dtype``) with every tag filled in and the values zero:
        fill the fields and ``tobytes()`` is the protobuf encoding. For writers that encode
        into their own buffers (the truth log); ValueError when the dtype has no fixed wire
        layout."""
        if self.wire_dtype is None:
            raise ValueError(f"{self.full_name}: no fixed wire layout (the dtype has strings)")
        wire = np.zeros(n, dtype=self.wire_dtype)
        for tag_name, prefix in self._tags.items():
            wire[tag_name] = np.frombuffer(prefix, dtype="u1")
        return wire

    def encode(self, batch: np.ndarray) -> list[bytes]:
        """Serialize each record of ``batch`` (array of ``dtype``) to protobuf bytes."""
        if self.wire_dtype is None:
            return [_encode_one(self.message_class, self.fields, rec) for rec in batch]
        wire = self.wire_template(len(batch))
        for pf in self.fields:
            wire[pf.name] = batch[pf.name]
        buf = wire.tobytes()
        size = self.wire_dtype.itemsize
        return [buf[i : i + size] for i in range(0, len(buf), size)]

    def decode(self, datas: list[bytes]) -> np.ndarray:
        """Decode messages written with this schema into an array of ``dtype`` (in order)."""
        if self.wire_dtype is not None and datas:
            size = self.wire_dtype.itemsize
            if all(len(d) == size for d in datas):
                wire = np.frombuffer(b"".join(datas), dtype=self.wire_dtype)
                if all(
                    np.array_equal(wire[t], np.broadcast_to(np.frombuffer(p, "u1"), wire[t].shape))
                    for t, p in self._tags.items()
                ):
                    out = np.empty(len(wire), dtype=self.dtype)
                    for pf in self.fields:
                        out[pf.name] = wire[pf.name]
                    return out
        arr, _missing = decode_generic(datas, self.message_class, self.dtype)
        return arr


def _encode_one(message_class: type, fields: list[ProtoField], rec) -> bytes:
    """Generic (slow) path: fill a protobuf object field by field."""
    msg = message_class()
    for pf in fields:
        value = rec[pf.name]
        if pf.repeated:
            getattr(msg, pf.name).extend(value.tolist())
        elif pf.wire_value_bytes == 0:
            setattr(msg, pf.name, bytes(value).rstrip(b"\0").decode("utf-8", errors="replace"))
        else:
            setattr(msg, pf.name, value.item())
    return msg.SerializeToString()


def decode_generic(
    datas: list[bytes], message_class: type, dtype: np.dtype
) -> tuple[np.ndarray, list[str]]:
    """Decode with the protobuf runtime, mapping fields by *name* into ``dtype``.

    Works for any layout: fields of ``dtype`` absent from the message's schema stay zero and
    are returned in ``missing``; extra schema fields are ignored. Repeated fields are cut or
    zero-padded to the dtype's length.
    """
    dtype = np.dtype(dtype)
    out = np.zeros(len(datas), dtype=dtype)
    known = message_class.DESCRIPTOR.fields_by_name
    missing = [name for name in dtype.names if name not in known]
    msgs = [message_class.FromString(d) for d in datas]
    for name in dtype.names:
        if name in missing or not msgs:
            continue
        ftype = dtype.fields[name][0]
        if ftype.subdtype:
            n = ftype.subdtype[1][0]
            out[name] = [(list(getattr(m, name))[:n] + [0] * n)[:n] for m in msgs]
        elif ftype.kind == "S":
            out[name] = [getattr(m, name).encode("utf-8") for m in msgs]
        else:
            out[name] = [getattr(m, name) for m in msgs]
    return out, missing
