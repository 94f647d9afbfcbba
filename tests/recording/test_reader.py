"""Writer -> reader round trips, truncated files, recover, and clear errors for bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.writer import Writer

from rtctl.recording.codec import RecordCodec
from rtctl.recording.reader import LogError, read_cycles, read_session
from rtctl.recording.record import CYCLE_DTYPE, LoopState, make_event
from rtctl.recording.recover import recover
from rtctl.recording.writer import McapLogWriter, SessionInfo, WriterConfig, session_metadata
from tests.recording.helpers import random_cycles

MAGIC = b"\x89MCAP0\r\n"
CONFIG_TOML = "rate_hz = 2000\n[limits]\ncurrent_A = 3.0\n"


def write_log(path, cycles, flush_every=0, **cfg):
    """Write ``cycles`` (+ two events) with McapLogWriter; flush every n records."""
    meta = session_metadata(SessionInfo(CONFIG_TOML, "sha256:abc"), "2024-01-01T00:00:00+00:00")
    w = McapLogWriter(WriterConfig(path=path, **cfg), meta)
    w.write_events(np.array([make_event(1, 0, LoopState.IDLE, LoopState.RUNNING, "start")]))
    step = flush_every or len(cycles)
    for i in range(0, len(cycles), step):
        w.write_cycles(cycles[i : i + step])
        if flush_every:
            w.flush()
    w.write_events(np.array([make_event(9, len(cycles), LoopState.RUNNING, LoopState.DONE, "end")]))
    w.close()
    return w


def test_round_trip_all_fields_metadata_and_events(tmp_path):
    cycles = random_cycles(3000, seed=10)
    path = tmp_path / "run.mcap"
    write_log(path, cycles)
    log = read_cycles(path)
    assert log.complete
    assert log.cycles.dtype == CYCLE_DTYPE and log.cycles.tobytes() == cycles.tobytes()
    assert log.meta["config"]["toml"] == CONFIG_TOML
    session = log.meta["session"]
    assert session["schedule_hash"] == "sha256:abc" and session["numpy_version"] == np.__version__
    assert {"rtctl_version", "python_version", "start_wall_time_iso"} <= session.keys()
    assert [(e.from_state, e.to_state, e.cause) for e in log.events] == [
        (LoopState.IDLE, LoopState.RUNNING, "start"),
        (LoopState.RUNNING, LoopState.DONE, "end"),
    ]


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_truncated_file_reads_every_flushed_chunk(tmp_path, compression):
    cycles = random_cycles(1000, seed=11)
    full = tmp_path / "full.mcap"
    write_log(full, cycles, flush_every=100, compression=compression)
    data = full.read_bytes()
    rng = np.random.default_rng(12)
    cuts = sorted(rng.integers(len(data) // 10, len(data) - 1, 12).tolist())
    for cut in cuts:
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        try:
            log = read_cycles(part)
        except LogError as exc:
            assert "cut off before the first complete chunk" in str(exc)
            continue
        n = len(log.cycles)
        assert not log.complete and n % 100 == 0  # whole flushed chunks, nothing partial
        assert log.cycles.tobytes() == cycles[:n].tobytes()
        fixed = recover(part, tmp_path / f"fixed{cut}.mcap")
        assert not fixed.complete_input and fixed.messages_kept >= n
        again = read_cycles(fixed.out_path)
        assert again.complete and again.cycles.tobytes() == cycles[:n].tobytes()
        assert again.meta["session"]["schedule_hash"] == "sha256:abc"


def test_recover_of_a_complete_file_is_lossless_and_not_duplicated(tmp_path):
    cycles = random_cycles(500, seed=13)
    write_log(tmp_path / "a.mcap", cycles, flush_every=64)
    res = recover(tmp_path / "a.mcap", tmp_path / "b.mcap")
    assert res.complete_input and not res.lossy and res.bytes_unreadable == 0
    assert res.messages_kept == 502 and res.metadata_kept == 2
    log = read_cycles(res.out_path)
    assert log.complete and log.cycles.tobytes() == cycles.tobytes() and len(log.events) == 2


def test_recover_refuses_to_overwrite_its_input(tmp_path):
    write_log(tmp_path / "a.mcap", random_cycles(10, seed=14))
    with pytest.raises(LogError, match="overwrite"):
        recover(tmp_path / "a.mcap", tmp_path / "a.mcap")


def test_corrupt_chunk_stops_the_read_at_the_last_good_chunk(tmp_path):
    cycles = random_cycles(400, seed=15)
    path = tmp_path / "c.mcap"
    write_log(path, cycles, flush_every=100, compression="none")
    data = bytearray(path.read_bytes())
    data[len(data) * 3 // 5] ^= 0xFF  # somewhere in the third or fourth chunk
    path.write_bytes(bytes(data))
    log = read_cycles(path)
    assert not log.complete and "corrupt" in log.meta["reader"]["scan_error"]
    assert 0 < len(log.cycles) < 400 and log.cycles.tobytes() == cycles[: len(log.cycles)].tobytes()


def test_rotation_splits_into_complete_segments(tmp_path):
    cycles = random_cycles(6000, seed=16)
    w = write_log(tmp_path / "rot.mcap", cycles, flush_every=500, max_file_bytes=64 * 1024)
    assert w.files_opened >= 3 and w.paths[1].name == "rot-0001.mcap"
    for p in w.paths:
        assert read_cycles(p).complete
    log = read_session(tmp_path / "rot.mcap")
    assert log.cycles.tobytes() == cycles.tobytes() and log.complete
    assert log.meta["reader"]["segments"] == str(w.files_opened)


def test_old_file_without_newer_fields_reads_with_a_note(tmp_path):
    old = np.dtype([d for d in CYCLE_DTYPE.descr if d[0] != "correction_A_per_m"])
    codec = RecordCodec(old, "CycleRecord")
    full = random_cycles(20, seed=17)
    batch = np.zeros(20, old)
    for name in old.names:
        batch[name] = full[name]
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(codec.full_name, "protobuf", codec.schema_data)
        cid = w.register_channel("/cycle", "protobuf", sid)
        for rec, data in zip(batch, codec.encode(batch), strict=True):
            w.add_message(cid, int(rec["t_ns"]), data, int(rec["t_ns"]))
        w.finish()
    log = read_cycles(path)
    assert log.meta["reader"]["missing_fields"] == "correction_A_per_m"
    assert np.array_equal(log.cycles["cycle"], full["cycle"])
    assert not log.cycles["correction_A_per_m"].any()


# ---- bad inputs: always a LogError naming the file ------------------------------------


def _foreign_mcap(path):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(library="someone-else")
        sid = w.register_schema("Point", "jsonschema", b"{}")
        cid = w.register_channel("/points", "json", sid)
        w.add_message(cid, 1, json.dumps({"x": 1}).encode(), 1)
        w.finish()


def _json_cycle_mcap(path):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("rtctl.CycleRecord", "jsonschema", b"{}")
        cid = w.register_channel("/cycle", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: None, "no such file"),
        (lambda p: p.write_bytes(b""), "empty file"),
        (lambda p: p.write_bytes(np.random.default_rng(0).bytes(4096)), "not an MCAP file"),
        (lambda p: p.write_text("t_ns,cycle\n1,2\n"), "not an MCAP file"),
        (lambda p: p.write_bytes(MAGIC), "cut off before the first complete chunk"),
        (lambda p: p.write_bytes(MAGIC + np.random.default_rng(1).bytes(999)), "cut off"),
        (_foreign_mcap, "no /cycle channel (topics: /points)"),
        (_json_cycle_mcap, "expected protobuf rtctl.CycleRecord"),
    ],
    ids=["missing", "empty", "random", "text", "magic-only", "magic-garbage", "foreign", "json"],
)
def test_bad_files_raise_log_error_naming_the_path(tmp_path, make, message):
    path = tmp_path / "bad.mcap"
    make(path)
    with pytest.raises(LogError) as info:
        read_cycles(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_directory_is_not_a_log(tmp_path):
    with pytest.raises(LogError, match="not a regular file"):
        read_cycles(tmp_path)


def test_recover_of_non_mcap_raises_log_error(tmp_path):
    (tmp_path / "x.mcap").write_text("hello")
    with pytest.raises(LogError, match="not an MCAP file"):
        recover(tmp_path / "x.mcap", tmp_path / "y.mcap")
