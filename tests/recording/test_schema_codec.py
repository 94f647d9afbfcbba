"""Protobuf schema derived from the dtype, and the batch codec."""

from __future__ import annotations

import io

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.writer import Writer as ProtobufWriter

from rtctl.recording.codec import RecordCodec, decode_generic
from rtctl.recording.record import CYCLE_DTYPE, EVENT_DTYPE, make_event
from rtctl.recording.schema import message_class, proto_fields
from tests.recording.helpers import random_cycles

_FDP = descriptor_pb2.FieldDescriptorProto


def test_schema_follows_the_dtype():
    cls = message_class(CYCLE_DTYPE, "CycleRecord")
    desc = cls.DESCRIPTOR
    assert desc.full_name == "rtctl.CycleRecord"
    assert [f.name for f in desc.fields] == list(CYCLE_DTYPE.names)
    assert [f.number for f in desc.fields] == list(range(1, len(CYCLE_DTYPE.names) + 1))
    by_name = desc.fields_by_name
    assert by_name["t_ns"].type == _FDP.TYPE_SFIXED64
    assert by_name["position_meas_m"].type == _FDP.TYPE_DOUBLE
    assert by_name["state"].type == _FDP.TYPE_FIXED32
    assert by_name["rejected"].is_repeated and by_name["rejected"].is_packed


def test_adding_a_field_to_the_dtype_adds_it_to_the_schema():
    extended = np.dtype(CYCLE_DTYPE.descr + [("coil_temp_K", "<f4")])
    fields = proto_fields(extended)
    assert fields[-1].name == "coil_temp_K" and fields[-1].proto_type == _FDP.TYPE_FLOAT
    codec = RecordCodec(extended, "CycleRecord")
    batch = np.zeros(3, extended)
    batch["coil_temp_K"] = [300.5, 301.0, 302.25]
    assert np.array_equal(codec.decode(codec.encode(batch))["coil_temp_K"], batch["coil_temp_K"])


def test_fast_encoding_is_standard_protobuf():
    codec = RecordCodec(CYCLE_DTYPE, "CycleRecord")
    batch = random_cycles(50, seed=1)
    for rec, data in zip(batch, codec.encode(batch), strict=True):
        msg = codec.message_class.FromString(data)
        for name in CYCLE_DTYPE.names:
            got = getattr(msg, name)
            assert np.array_equal(np.asarray(list(got) if name == "rejected" else got), rec[name])


def test_messages_from_the_protobuf_runtime_decode_too():
    codec = RecordCodec(CYCLE_DTYPE, "CycleRecord")
    batch = random_cycles(20, seed=2)
    batch["du_A_per_m"][::2] = 0.0  # the runtime omits zero fields: sizes differ
    datas = []
    for rec in batch:
        msg = codec.message_class()
        for name in CYCLE_DTYPE.names:
            if name == "rejected":
                msg.rejected.extend(rec[name].tolist())
            else:
                setattr(msg, name, rec[name].item())
        datas.append(msg.SerializeToString())
    assert codec.decode(datas).tobytes() == batch.tobytes()


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(CYCLE_DTYPE, st.integers(1, 30)))
def test_fast_round_trip_is_bit_exact(batch):
    codec = RecordCodec(CYCLE_DTYPE, "CycleRecord")
    assert codec.decode(codec.encode(batch)).tobytes() == batch.tobytes()


def test_event_codec_handles_text():
    codec = RecordCodec(EVENT_DTYPE, "StateEvent")
    assert codec.wire_dtype is None  # strings: generic path
    batch = np.array([make_event(5, 6, 1, 2, "über-current"), make_event(7, 8, 2, 4, "")])
    assert codec.decode(codec.encode(batch)).tobytes() == batch.tobytes()


def test_old_layout_decodes_by_name_with_missing_fields_zero():
    old = np.dtype([d for d in CYCLE_DTYPE.descr if d[0] not in ("correction_A_per_m", "flags")])
    old_codec = RecordCodec(old, "CycleRecord")
    full = random_cycles(10, seed=3)
    old_batch = np.zeros(10, old)
    for name in old.names:
        old_batch[name] = full[name]
    arr, missing = decode_generic(old_codec.encode(old_batch), old_codec.message_class, CYCLE_DTYPE)
    assert missing == ["correction_A_per_m", "flags"]
    assert np.array_equal(arr["position_meas_m"], full["position_meas_m"])
    assert not arr["flags"].any() and not arr["correction_A_per_m"].any()


def test_mcap_protobuf_support_writes_and_decodes_the_dynamic_class():
    codec = RecordCodec(CYCLE_DTYPE, "CycleRecord")
    batch = random_cycles(5, seed=4)
    buf = io.BytesIO()
    with ProtobufWriter(buf) as writer:
        for rec, data in zip(batch, codec.encode(batch), strict=True):
            msg = codec.message_class.FromString(data)
            writer.write_message("/cycle", msg, log_time=int(rec["t_ns"]), publish_time=0)
    buf.seek(0)
    reader = make_reader(buf, decoder_factories=[DecoderFactory()])
    decoded = [m for _, _, _, m in reader.iter_decoded_messages()]
    assert [m.cycle for m in decoded] == batch["cycle"].tolist()
    assert [m.innovation_m for m in decoded] == batch["innovation_m"].tolist()


def test_wire_template_filled_is_the_encoding():
    codec = RecordCodec(CYCLE_DTYPE, "CycleRecord")
    batch = random_cycles(5, seed=41)
    wire = codec.wire_template(len(batch))
    for name in CYCLE_DTYPE.names:
        wire[name] = batch[name]
    size = codec.wire_dtype.itemsize
    raw = wire.tobytes()
    assert [raw[i:i + size] for i in range(0, len(raw), size)] == codec.encode(batch)
    with pytest.raises(ValueError, match="no fixed wire layout"):
        RecordCodec(EVENT_DTYPE, "EventRecord").wire_template()
