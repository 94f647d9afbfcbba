"""Shared-memory SPSC ring."""

from __future__ import annotations

import multiprocessing
import os
import time

import numpy as np
import pytest

from rtctl.recording.record import CYCLE_DTYPE, EVENT_DTYPE, new_cycle_record
from rtctl.recording.ring import Ring
from tests.recording.helpers import child_push, random_cycles


@pytest.fixture
def ring():
    r = Ring.create(8, CYCLE_DTYPE, "test")
    yield r
    r.close()
    r.unlink()


def test_capacity_must_be_a_power_of_two():
    with pytest.raises(ValueError, match="power of two"):
        Ring.create(12, CYCLE_DTYPE)


def test_full_ring_drops_new_records_and_counts_them(ring):
    recs = random_cycles(11, seed=1)
    accepted = [ring.push(r) for r in recs]
    assert accepted == [True] * 8 + [False] * 3
    assert ring.dropped == 3 and ring.fill() == 8 and ring.written == 8
    out = ring.pop_batch(100)
    assert out.tobytes() == recs[:8].tobytes()  # the oldest records win
    assert ring.fill() == 0 and ring.read == 8


def test_wraparound_keeps_order_over_many_laps(ring):
    recs = random_cycles(1000, seed=2)
    rng = np.random.default_rng(3)
    got, i, refused = [], 0, 0
    while i < len(recs):
        for _ in range(int(rng.integers(1, 12))):  # sometimes more than fits: retried later
            if i < len(recs):
                if ring.push(recs[i]):
                    i += 1
                else:
                    refused += 1
        got.append(ring.pop_batch(int(rng.integers(1, 9))))
    got.append(ring.pop_batch(8))
    assert np.concatenate(got).tobytes() == recs.tobytes()
    assert refused > 0 and ring.dropped == refused
    assert ring.written == ring.read == 1000


def test_pop_returns_a_copy(ring):
    rec = new_cycle_record()
    rec["cycle"] = 5
    ring.push(rec)
    out = ring.pop_batch(1)
    rec["cycle"] = 6
    ring.push(rec)
    assert out["cycle"][0] == 5 and ring.pop_batch(1)["cycle"][0] == 6


def test_push_accepts_a_one_element_array(ring):
    arr = random_cycles(1, seed=4)
    assert ring.push(arr)
    assert ring.pop_batch(1).tobytes() == arr.tobytes()


def test_attach_checks_layout_and_ownership(ring):
    with pytest.raises(ValueError, match="layout"):
        Ring.attach(ring.name, EVENT_DTYPE)
    other = Ring.attach(ring.name, CYCLE_DTYPE)
    rec = new_cycle_record()
    rec["cycle"] = 42
    other.push(rec)
    assert ring.pop_batch(4)["cycle"].tolist() == [42]
    with pytest.raises(RuntimeError, match="only the creating process"):
        other.unlink()
    other.close()
    other.close()  # idempotent


def test_push_from_a_child_process_reads_in_the_parent():
    n = 5000
    ring = Ring.create(1024, CYCLE_DTYPE, "test")
    try:
        ctx = multiprocessing.get_context("spawn")
        proc = ctx.Process(target=child_push, args=(ring.name, n, 7))
        proc.start()
        parts, deadline = [], time.monotonic() + 20
        while sum(len(p) for p in parts) < n and time.monotonic() < deadline:
            parts.append(ring.pop_batch(300))
            time.sleep(0.001)
        proc.join(10)
        assert proc.exitcode == 0
        assert np.concatenate(parts).tobytes() == random_cycles(n, 7).tobytes()
        assert ring.written == ring.read == n
    finally:
        ring.close()
        ring.unlink()


def test_push_keeps_nothing_it_allocates():
    """A push copies the record into its slot and moves the index: 5000 pushes (over the
    ring's wrap, through a pop) leave no memory behind them. What a push costs is measured
    in tools/bench_recording.py against a bare numpy slot assignment in the same run
    (BENCHMARKS.md, Recording); a timed assert here failed under the parallel test run
    (5.1 µs a push with the other worker busy, 2.2 µs alone)."""
    import tracemalloc

    ring = Ring.create(1 << 12, CYCLE_DTYPE, "alloc")
    rec = random_cycles(1, seed=5)[0]
    try:
        for _ in range(100):                 # numpy's and the interpreter's first-use caches
            ring.push(rec)
        ring.pop_batch(1 << 12)
        tracemalloc.start()
        try:
            before = tracemalloc.take_snapshot()
            for i in range(5000):
                ring.push(rec)
                if i == 3000:
                    ring.pop_batch(1 << 12)  # the consumer frees room: the writer wraps
            after = tracemalloc.take_snapshot()
        finally:
            tracemalloc.stop()
        grown = sum(d.size_diff for d in after.compare_to(before, "filename")
                    if "ring.py" in str(d.traceback) and d.size_diff > 0)
        assert grown < 1024, grown
        assert ring.dropped == 0
        got = ring.pop_batch(1 << 12)
        assert got.size == 5000 - 3001 and got[-1] == rec
    finally:
        ring.close()
        ring.unlink()


def _resident_kib(shm_name: str) -> int:
    """Rss of this process's mapping of /dev/shm/<shm_name>, from /proc/self/smaps."""
    rss, inside = 0, False
    with open("/proc/self/smaps") as f:
        for line in f:
            if "-" in line.split(" ", 1)[0]:              # a mapping's header line
                inside = line.rstrip().endswith("/dev/shm/" + shm_name)
            elif inside and line.startswith("Rss:"):
                rss += int(line.split()[1])
    return rss


@pytest.mark.skipif(not os.path.exists("/proc/self/smaps"),
                    reason="needs Linux /proc/self/smaps")
def test_new_ring_is_prefaulted_in_its_owner():
    """Every page is resident when `create` returns: the producer (the owner) never takes
    the first-write page fault of a tmpfs hole inside a cycle."""
    capacity = 1 << 12
    r = Ring.create(capacity, CYCLE_DTYPE, "prefault")
    try:
        want_kib = capacity * CYCLE_DTYPE.itemsize // 1024
        assert _resident_kib(r.name) >= want_kib
    finally:
        r.close()
        r.unlink()
