"""Recorder process end to end: round trip, SIGKILL + recover, ENOSPC, rotation, rerun save."""

from __future__ import annotations

import errno
import multiprocessing
import os
import signal
import time
from multiprocessing import shared_memory

import numpy as np
import pytest

from rtctl.recording.reader import read_attachments, read_cycles, read_session
from rtctl.recording.record import LoopState, make_event
from rtctl.recording.recorder import RecorderConfig, RecorderHandle
from rtctl.recording.recover import recover
from rtctl.recording.status import RecorderPhase
from rtctl.recording.writer import SessionInfo
from tests.recording.helpers import child_loop_then_die, paced_push, push_all, random_cycles

RATE_HZ = 2000
FLUSH_S = 0.05


def wait_until(pred, timeout_s=10.0):
    """Poll ``pred`` every 5 ms; True once it holds, False at the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture
def handles():
    """Recorder handles made by a test; stopped afterwards even if the test fails."""
    made = []
    yield made
    for h in made:
        h.stop(timeout_s=2.0)


def start(handles, tmp_path, name="run.mcap", **kw):
    cfg = RecorderConfig(
        path=tmp_path / name,
        flush_period_s=FLUSH_S,
        session=SessionInfo(
            config_toml="rate_hz = 2000\n",
            schedule_hash="h123",
            attachments=(("schedule.npz", "application/octet-stream", b"\x00sched\xff"),),
        ),
        **kw,
    )
    h = RecorderHandle(cfg)
    handles.append(h)
    h.start()
    return h


def test_round_trip_through_the_recorder_process(handles, tmp_path):
    h = start(handles, tmp_path, ring_capacity=1 << 15)  # holds all 20k: no drops on a busy VM
    cycles = random_cycles(20_000, seed=20)
    assert h.alive() and h.error() == ""
    assert h.push_event(make_event(0, 0, LoopState.ARMED, LoopState.RUNNING, "go"))
    assert push_all(h.push, cycles[:10_000]) == 10_000
    time.sleep(0.02)
    assert push_all(h.push, cycles[10_000:]) == 10_000
    h.events.push(make_event(9, 20_000, LoopState.RUNNING, LoopState.DONE, "end", 2))
    stats = h.stop(timeout_s=10)
    assert stats.clean and stats.cycles_written == 20_000 and stats.events_written == 2
    assert stats.cycles_dropped == 0 and stats.files == [tmp_path / "run.mcap"]
    assert stats.bytes_written == (tmp_path / "run.mcap").stat().st_size
    log = read_cycles(tmp_path / "run.mcap")
    assert log.complete and log.cycles.tobytes() == cycles.tobytes()
    assert [e.cause for e in log.events] == ["go", "end"] and log.events[1].cause_code == 2
    assert log.meta["session"]["schedule_hash"] == "h123"
    assert log.meta["config"]["toml"] == "rate_hz = 2000\n"
    assert read_attachments(tmp_path / "run.mcap") == {
        "schedule.npz": ("application/octet-stream", b"\x00sched\xff")
    }
    assert not h.alive()


def test_sigkill_loses_at_most_one_flush_window(handles, tmp_path):
    """Push at 2 kHz, pause > flush period (all must survive), push again, SIGKILL at once.

    The flush policy bounds what the recorder had *popped* but not yet flushed: at most
    100 ms at 2 kHz (200 records). Records still in the ring at the kill are lost too; that
    backlog is ~0 unless the VM starves the recorder, so it is asserted separately.
    """
    h = start(handles, tmp_path)
    cycles = random_cycles(1200, seed=21)
    paced_push(h.push, cycles[:600], 1 / RATE_HZ)
    time.sleep(4 * FLUSH_S)
    paced_push(h.push, cycles[600:], 1 / RATE_HZ)
    os.kill(h.pid, signal.SIGKILL)
    popped = h.cycles.read
    assert wait_until(lambda: not h.alive())
    stats = h.stop(timeout_s=1)
    assert stats.phase == RecorderPhase.FAILED and stats.exitcode == -signal.SIGKILL
    assert "recorder process died (exit code -9)" in stats.error_text
    killed = read_cycles(tmp_path / "run.mcap")
    assert not killed.complete
    res = recover(tmp_path / "run.mcap", tmp_path / "fixed.mcap")
    log = read_cycles(res.out_path)
    assert log.complete and not res.complete_input
    kept = log.cycles["cycle"]
    assert np.array_equal(kept, np.arange(len(kept)))  # a gap-free prefix
    assert log.cycles.tobytes() == cycles[: len(kept)].tobytes()
    assert len(kept) >= 600  # everything before the pause was flushed
    assert popped - len(kept) <= 0.1 * RATE_HZ  # at most 100 ms of drained records lost
    assert 1200 - popped <= 0.1 * RATE_HZ  # and the recorder was keeping up
    assert killed.cycles.tobytes() == log.cycles.tobytes()
    assert stats.cycles_written <= len(kept)   # counted written only once in a flushed chunk


def test_sigterm_drains_and_finishes_the_file_after_the_grace(handles, tmp_path):
    h = start(handles, tmp_path, sigterm_grace_s=0.3)
    cycles = random_cycles(3000, seed=22)
    push_all(h.push, cycles)
    os.kill(h.pid, signal.SIGTERM)
    t_term = time.monotonic()
    assert wait_until(lambda: not h.alive())
    assert time.monotonic() - t_term >= 0.3
    stats = h.stop()
    assert stats.clean and stats.cycles_written == 3000
    assert read_cycles(tmp_path / "run.mcap").cycles.tobytes() == cycles.tobytes()


def test_sigterm_to_the_process_group_keeps_the_recorder_until_the_loop_stops(handles,
                                                                              tmp_path):
    """systemd (KillMode=control-group) and Ctrl-C signal the loop and the recorder at once:
    the loop then still ramps down for a while, and the recorder must keep writing what it
    pushes until it asks the recorder to stop (within sigterm_grace_s, default 2 s)."""
    h = start(handles, tmp_path)
    cycles = random_cycles(2000, seed=29)
    push_all(h.push, cycles[:1000])
    os.kill(h.pid, signal.SIGTERM)
    paced_push(h.push, cycles[1000:], 1 / RATE_HZ)           # 0.5 s of ramp-down records
    assert h.alive() and h.error() == ""
    stats = h.stop(timeout_s=10)
    assert stats.clean and stats.cycles_written == 2000
    assert read_cycles(tmp_path / "run.mcap").cycles.tobytes() == cycles.tobytes()


def test_disk_full_is_reported_and_the_producer_never_blocks(handles, tmp_path):
    """Segment 1 is /dev/full: the first file completes, then every write fails ENOSPC."""
    (tmp_path / "run-0001.mcap").symlink_to("/dev/full")
    h = start(handles, tmp_path, max_file_bytes=32 * 1024, ring_capacity=1024)
    cycles = random_cycles(6000, seed=23)
    accepted = paced_push(h.push, cycles[:2000], 0.0001)
    assert wait_until(lambda: h.error() != "")
    accepted += push_all(h.push, cycles[2000:4000])
    time.sleep(0.05)
    accepted += push_all(h.push, cycles[4000:])
    assert h.alive()  # still draining and discarding
    assert "No space left on device" in h.error()
    stats = h.stop(timeout_s=5)
    assert stats.last_errno == errno.ENOSPC and stats.error_count >= 1
    assert stats.cycles_dropped == 6000 - accepted
    assert stats.cycles_written + stats.cycles_discarded == accepted
    assert stats.cycles_discarded > 0 and stats.phase == RecorderPhase.FINISHED
    first = read_cycles(tmp_path / "run.mcap")
    assert first.complete and first.cycles.tobytes() == cycles[: len(first.cycles)].tobytes()
    assert len(first.cycles) > 0


def test_unwritable_path_from_the_start_still_drains(handles, tmp_path):
    h = start(handles, tmp_path, name="missing-dir/run.mcap")
    assert push_all(h.push, random_cycles(500, seed=24)) == 500
    assert wait_until(lambda: h.stats().cycles_discarded == 500)
    assert h.alive() and "No such file" in h.error()
    stats = h.stop()
    assert stats.cycles_written == 0 and stats.last_errno == errno.ENOENT


def test_rotation_files_hold_every_record(handles, tmp_path):
    h = start(handles, tmp_path, max_file_bytes=128 * 1024)
    cycles = random_cycles(20_000, seed=25)
    for i in range(0, 20_000, 2_000):
        push_all(h.push, cycles[i : i + 2_000])
        time.sleep(0.06)  # let flushes (and so rotations) happen along the way
    stats = h.stop(timeout_s=10)
    assert stats.clean and len(stats.files) >= 3
    assert all(read_cycles(p).complete for p in stats.files)
    log = read_session(tmp_path / "run.mcap")
    assert log.complete and log.cycles.tobytes() == cycles.tobytes()
    assert stats.bytes_written == sum(p.stat().st_size for p in stats.files)


def test_rerun_save_writes_an_rrd(handles, tmp_path):
    rrd = tmp_path / "live.rrd"
    h = start(handles, tmp_path, rerun=f"save:{rrd}", rerun_every=10)
    push_all(h.push, random_cycles(4000, seed=26))
    stats = h.stop(timeout_s=20)
    assert stats.clean, stats.error_text
    assert rrd.exists() and rrd.stat().st_size > 1000


def test_bad_rerun_spec_is_refused_before_anything_starts(tmp_path):
    h = RecorderHandle(RecorderConfig(path=tmp_path / "run.mcap", rerun="bogus"))
    with pytest.raises(ValueError, match="rerun spec 'bogus'"):
        h.start()
    assert h.pid is None and not (tmp_path / "run.mcap").exists()


def test_loop_process_death_makes_the_recorder_finish_the_file(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    ours, theirs = ctx.Pipe()
    path = tmp_path / "orphan.mcap"
    loop = ctx.Process(target=child_loop_then_die, args=(str(path), 3000, 28, theirs))
    loop.start()
    assert ours.poll(30), "loop child never reported"
    recorder_pid, names = ours.recv()
    loop.join(10)
    assert loop.exitcode == 3
    try:
        assert wait_until(lambda: not _pid_alive(recorder_pid), timeout_s=15)
        log = read_cycles(path)
        assert log.complete and log.cycles.tobytes() == random_cycles(3000, 28).tobytes()
    finally:
        for name in names:  # the dead loop owned these blocks
            try:
                block = shared_memory.SharedMemory(name=name)
            except FileNotFoundError:
                continue
            block.close()
            block.unlink()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_live_view_batches_sends_and_loses_no_row(tmp_path, monkeypatch):
    """Rows are queued and sent at most every send_period_s; close sends the rest. Every
    10th cycle reaches the .rrd exactly once, in far fewer send_columns calls than passes."""
    from rtctl.recording.live import LiveView, RerunSpec
    from tests.logtools.test_replay import rrd_rows

    rrd = tmp_path / "batched.rrd"
    live = LiveView(RerunSpec("save", str(rrd)), 10, config_home=tmp_path / "cfg",
                    send_period_s=3600.0)
    calls = []
    real = live.rec.send_columns
    monkeypatch.setattr(live.rec, "send_columns", lambda *a, **k: (calls.append(a[0]),
                                                                   real(*a, **k)))
    cycles = random_cycles(4000, seed=27)
    cycles["cycle"] = np.arange(4000)
    sent_early = sum(live.send(cycles[i:i + 4]) for i in range(0, 4000, 4))   # 1000 passes
    assert sent_early == 0 and calls == []
    live.close()
    rows = rrd_rows(rrd)
    assert rows["/position_um/measured"] == 400 and rows["/timing_us/compute"] == 400
    assert len(calls) == 10                        # one call per series for the whole run
