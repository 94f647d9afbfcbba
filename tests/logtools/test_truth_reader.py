"""The batched, crash-tolerant truth reader against plant_sim's own reader."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.writer import Writer

from rtctl.logtools.truth_reader import read_truth_log
from rtctl.recording.codec import RecordCodec
from rtctl.recording.scan import LogError
from rtctl.recording.truth_format import TRUTH_DTYPE, TRUTH_MESSAGE, TRUTH_TOPIC, read_truth
from tests.logtools.helpers import synthetic_truth, truncate, write_truth


def test_reads_what_plant_sim_reads(session):
    path = session[0] / "truth.mcap"
    got = read_truth_log(path)
    assert got.complete and got.error == "" and got.readable_bytes == got.size_bytes
    assert got.records.size > 0
    np.testing.assert_array_equal(got.records, read_truth(path))
    assert "config" in got.meta and "plant_sim" in got.meta


def test_cut_file_gives_the_complete_chunks_before_the_cut(tmp_path):
    recs = synthetic_truth(1000, seed=1)
    path = tmp_path / "truth.mcap"
    write_truth(path, recs, batch_records=400)                # 10 chunks
    truncate(path, 0.55)
    got = read_truth_log(path)
    assert not got.complete and "cut" in got.error
    assert 0 < got.records.size < recs.size and got.records.size % 400 == 0
    np.testing.assert_array_equal(got.records, recs[:got.records.size])


def test_mixed_chunks_written_by_mcap_writer_decode_the_same(tmp_path):
    """mcap's own Writer puts schema, channel and messages in one chunk (the walk path)."""
    recs = synthetic_truth(50, seed=2)
    codec = RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE)
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096)
        w.start()
        sid = w.register_schema(codec.full_name, "protobuf", codec.schema_data)
        other = w.register_channel("/other", "protobuf", sid)
        ch = w.register_channel(TRUTH_TOPIC, "protobuf", sid)
        for i, data in enumerate(codec.encode(recs)):
            w.add_message(ch, int(recs["t_ns"][i]), data, int(recs["t_ns"][i]))
            if i % 7 == 0:
                w.add_message(other, int(recs["t_ns"][i]), data, int(recs["t_ns"][i]))
        w.finish()
    got = read_truth_log(path)
    assert got.complete
    np.testing.assert_array_equal(got.records, recs)


def test_a_controller_log_is_not_a_truth_log(session):
    with pytest.raises(LogError, match=r"controller\.mcap: no /truth channel.*/cycle"):
        read_truth_log(session[0] / "controller.mcap")
