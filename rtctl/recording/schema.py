"""Protobuf schema derived from a numpy structured dtype (never written by hand).

``file_descriptor_proto(dtype, "CycleRecord")`` builds, in code, a proto3 file
``rtctl/CycleRecord.proto`` with one message ``rtctl.CycleRecord`` whose fields follow the
dtype's fields in order (field number = position + 1). ``message_class`` turns it into a
usable class via a private ``DescriptorPool`` and ``message_factory.GetMessageClass``; MCAP
stores the serialized ``FileDescriptorSet`` as the channel schema (encoding ``protobuf``),
which is what Foxglove and ``rerun file.mcap`` need to decode and plot the fields.

Type mapping. Numeric types map to *fixed-width* protobuf scalars so that every field of a
record has a constant wire size and a whole batch can be encoded by one numpy copy
(``codec.py``); standard protobuf runtimes decode them like any other scalar:

    numpy   <i8 -> sfixed64   <u8 -> fixed64   <i4,<i2,i1 -> sfixed32   <u4,<u2,u1 -> fixed32
            <f8 -> double     <f4 -> float     ?  -> bool    S<n> -> string (UTF-8, NULs cut)
    a subarray field of shape (n,) -> packed ``repeated`` of the element type (n values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PROTO_PACKAGE = "rtctl"

_FDP = descriptor_pb2.FieldDescriptorProto

# numpy kind+itemsize -> (protobuf type, wire type, wire bytes per value, numpy wire dtype)
_SCALAR_MAP: dict[tuple[str, int], tuple[int, int, int, str]] = {
    ("i", 8): (_FDP.TYPE_SFIXED64, 1, 8, "<i8"),
    ("u", 8): (_FDP.TYPE_FIXED64, 1, 8, "<u8"),
    ("i", 4): (_FDP.TYPE_SFIXED32, 5, 4, "<i4"),
    ("i", 2): (_FDP.TYPE_SFIXED32, 5, 4, "<i4"),
    ("i", 1): (_FDP.TYPE_SFIXED32, 5, 4, "<i4"),
    ("u", 4): (_FDP.TYPE_FIXED32, 5, 4, "<u4"),
    ("u", 2): (_FDP.TYPE_FIXED32, 5, 4, "<u4"),
    ("u", 1): (_FDP.TYPE_FIXED32, 5, 4, "<u4"),
    ("f", 8): (_FDP.TYPE_DOUBLE, 1, 8, "<f8"),
    ("f", 4): (_FDP.TYPE_FLOAT, 5, 4, "<f4"),
    ("b", 1): (_FDP.TYPE_BOOL, 0, 1, "u1"),
}


@dataclass(frozen=True)
class ProtoField:
    """How one dtype field appears in protobuf.

    Attributes:
        name: field name (same as the dtype's).
        number: protobuf field number (1-based position in the dtype).
        proto_type: ``FieldDescriptorProto.TYPE_*``.
        count: number of values (1 for a scalar, n for a ``(n,)`` subarray).
        repeated: True for a subarray field.
        wire_type: protobuf wire type of one value (0 varint, 1 fixed64, 5 fixed32, 2 bytes).
        wire_value_bytes: bytes of one encoded value (0 for variable-length strings).
        wire_dtype: numpy dtype string of one value on the wire ('' for strings).
    """

    name: str
    number: int
    proto_type: int
    count: int
    repeated: bool
    wire_type: int
    wire_value_bytes: int
    wire_dtype: str


def proto_fields(dtype: np.dtype) -> list[ProtoField]:
    """Describe every field of a structured ``dtype`` as a protobuf field, in order."""
    dtype = np.dtype(dtype)
    if dtype.names is None:
        raise TypeError("a structured dtype is required")
    out = []
    for number, name in enumerate(dtype.names, start=1):
        ftype = dtype.fields[name][0]
        base, shape = ftype.subdtype if ftype.subdtype else (ftype, ())
        if len(shape) > 1:
            raise TypeError(f"field {name}: only 1-D subarrays map to repeated fields")
        count = int(shape[0]) if shape else 1
        if base.kind == "S":
            if shape:
                raise TypeError(f"field {name}: arrays of strings are not supported")
            out.append(ProtoField(name, number, _FDP.TYPE_STRING, 1, False, 2, 0, ""))
            continue
        key = (base.kind, base.itemsize)
        if key not in _SCALAR_MAP:
            raise TypeError(f"field {name}: numpy type {base} has no protobuf mapping")
        ptype, wire_type, nbytes, wdtype = _SCALAR_MAP[key]
        out.append(ProtoField(name, number, ptype, count, bool(shape), wire_type, nbytes, wdtype))
    return out


def file_descriptor_proto(
    dtype: np.dtype, message_name: str, package: str = PROTO_PACKAGE
) -> descriptor_pb2.FileDescriptorProto:
    """Build the proto3 ``FileDescriptorProto`` holding one message for ``dtype``."""
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"{package}/{message_name}.proto", package=package, syntax="proto3"
    )
    msg = fdp.message_type.add(name=message_name)
    for pf in proto_fields(dtype):
        label = _FDP.LABEL_REPEATED if pf.repeated else _FDP.LABEL_OPTIONAL
        msg.field.add(name=pf.name, number=pf.number, type=pf.proto_type, label=label)
    return fdp


def file_descriptor_set_bytes(dtype: np.dtype, message_name: str) -> bytes:
    """Serialized ``FileDescriptorSet`` for MCAP's schema record (encoding ``protobuf``)."""
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(file_descriptor_proto(dtype, message_name))
    return fds.SerializeToString()


def message_class_from_fds(fds_bytes: bytes, full_name: str) -> type:
    """Message class for ``full_name`` from a serialized ``FileDescriptorSet``.

    Uses a fresh private ``DescriptorPool`` so that different layouts with the same name
    (an old file and the current code) never collide.
    """
    pool = descriptor_pool.DescriptorPool()
    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    for fdp in fds.file:
        pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))


def message_class(dtype: np.dtype, message_name: str) -> type:
    """Protobuf message class ``rtctl.<message_name>`` for ``dtype`` (build once, reuse)."""
    return message_class_from_fds(
        file_descriptor_set_bytes(dtype, message_name), f"{PROTO_PACKAGE}.{message_name}"
    )
