"""Shared helpers for the recording tests (record generators, child-process bodies)."""

from __future__ import annotations

import time

import numpy as np

from rtctl.recording.record import CYCLE_DTYPE, FLAG_SENSOR_FRESH, LoopState
from rtctl.recording.ring import Ring

PERIOD_NS = 500_000  # 2 kHz loop


def random_cycles(n: int, seed: int, start_cycle: int = 0) -> np.ndarray:
    """``n`` plausible cycle records with every field populated (seeded)."""
    rng = np.random.default_rng(seed)
    out = np.zeros(n, dtype=CYCLE_DTYPE)
    k = np.arange(start_cycle, start_cycle + n)
    out["cycle"] = k
    out["t_ns"] = 1_000_000_000 + k * PERIOD_NS
    out["lateness_ns"] = rng.integers(-2_000, 200_000, n)
    out["compute_ns"] = rng.integers(20_000, 80_000, n)
    ref = 50e-6 + 50e-6 * np.sin(2 * np.pi * 100 * k * PERIOD_NS * 1e-9)
    out["position_ref_m"] = ref
    out["position_meas_m"] = ref + rng.normal(0, 1e-6, n)
    out["u_star_A_per_m"] = rng.normal(0, 5e3, n)
    out["du_A_per_m"] = rng.normal(0, 50, n)
    out["field_A_per_m"] = out["u_star_A_per_m"] + out["du_A_per_m"]
    out["current_cmd_A"] = out["field_A_per_m"] / 1e4
    out["est_position_m"] = ref + rng.normal(0, 0.3e-6, n)
    out["est_velocity_m_per_s"] = rng.normal(0, 0.03, n)
    out["innovation_m"] = rng.normal(0, 1e-7, n)
    out["state"] = rng.choice([s.value for s in LoopState], n)
    out["fault_flags"] = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
    out["rejected"] = np.cumsum(rng.integers(0, 2, (n, 8)), axis=0)
    out["correction_A_per_m"] = rng.normal(0, 10, n)
    out["flags"] = np.where(rng.random(n) < 0.9, FLAG_SENSOR_FRESH, 0)
    return out


def push_all(push, records: np.ndarray) -> int:
    """Push each record; returns how many were accepted."""
    return sum(bool(push(rec)) for rec in records)


def paced_push(push, records: np.ndarray, period_s: float) -> int:
    """Push one record per ``period_s`` (absolute deadlines, no catch-up bursts)."""
    accepted = 0
    next_t = time.perf_counter()
    for rec in records:
        accepted += bool(push(rec))
        next_t += period_s
        delay = next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.perf_counter()
    return accepted


def child_push(ring_name: str, n: int, seed: int) -> None:
    """Body of a producer child process: attach and push ``random_cycles(n, seed)``."""
    ring = Ring.attach(ring_name, CYCLE_DTYPE)
    try:
        for rec in random_cycles(n, seed):
            while not ring.push(rec):  # test-only: wait for the consumer instead of dropping
                time.sleep(0.0005)
    finally:
        ring.close()


def child_loop_then_die(path: str, n: int, seed: int, conn) -> None:
    """Body of a 'loop' process that starts a recorder, pushes, then dies abruptly.

    Sends (recorder pid, shared-memory block names) through ``conn`` before dying, so the
    test can clean up after the orphaned recorder.
    """
    from pathlib import Path

    from rtctl.recording.recorder import RecorderConfig, RecorderHandle

    handle = RecorderHandle(RecorderConfig(path=Path(path)))
    handle.start()
    push_all(handle.push, random_cycles(n, seed))
    names = [handle.cycles.name, handle.events.name, handle._status.name]
    conn.send((handle.pid, names))
    conn.close()
    import os

    os._exit(3)  # no stop(), no atexit: the recorder must notice on its own
