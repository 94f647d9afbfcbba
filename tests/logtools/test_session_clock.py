"""A realtime session's two logs on one clock: the schedule's origin at its cycle's deadline,
and a sync-mode truth (the emulator's node clock) moved onto the controller's."""

from __future__ import annotations

import numpy as np

from rtctl.analysis.metrics import on_controller_clock, running_window_ns, sync_truth_offset_ns
from rtctl.config import load_config
from rtctl.recording.record import CYCLE_DTYPE, LoopState
from rtctl.recording.truth_format import TRUTH_DTYPE

P = 500_000


def _cycles(t0_ns: int, n: int, lateness_ns) -> np.ndarray:
    c = np.zeros(n, dtype=CYCLE_DTYPE)
    c["cycle"] = np.arange(n)
    c["lateness_ns"] = lateness_ns
    c["t_ns"] = t0_ns + np.arange(n) * P + c["lateness_ns"]
    c["state"] = int(LoopState.RUNNING)
    c["schedule_index"] = np.arange(n) - 2
    c["state"][:2] = int(LoopState.ARMED)
    return c


def test_the_schedule_starts_at_its_cycles_deadline_not_its_late_wake():
    rng = np.random.default_rng(5)
    c = _cycles(10**12, 50, rng.integers(0, 400_000, 50))
    t0, t1 = running_window_ns(c)
    assert t0 == 10**12 + 2 * P and t1 == 10**12 + 49 * P


def test_a_sync_truth_is_moved_onto_the_controllers_clock():
    m = 4
    truth = np.zeros(30 * m, dtype=TRUTH_DTYPE)
    truth["cycle"] = np.repeat(np.arange(30), m)
    truth["substep"] = np.tile(np.arange(m), 30)
    t_emu0 = 7_000_000_123
    truth["t_ns"] = t_emu0 + truth["cycle"] * P + truth["substep"] * (P // m)
    c = _cycles(9_500_000_000, 25, np.random.default_rng(2).integers(0, 300_000, 25))
    sync = load_config(sets=["can.sync=true", "design.delay_s=5e-4",
                             "design.sensor_delay_s=5e-4"])
    assert sync_truth_offset_ns(truth, c, sync) == 9_500_000_000 - t_emu0
    moved = on_controller_clock(truth, c, sync)
    first = moved[moved["substep"] == 0]
    np.testing.assert_array_equal(first["t_ns"][:25], c["t_ns"] - c["lateness_ns"])
    assert sync_truth_offset_ns(truth, c, load_config()) == 0       # free-running: one clock
    assert on_controller_clock(truth, c, load_config()) is truth
