"""The realtime report's record accounting: deadlines the loop skipped before its first
record are overruns, not records missing from the log (a session whose first wake-up came
late reported missing_cycles = -7)."""

import numpy as np

from rtctl.analysis.metrics import controller_metrics
from rtctl.recording.record import CYCLE_DTYPE


def cycles_with(indices: list[int], overruns: list[int]) -> np.ndarray:
    c = np.zeros(len(indices), dtype=CYCLE_DTYPE)
    c["cycle"] = indices
    c["overruns"] = overruns
    c["t_ns"] = np.asarray(indices, dtype=np.int64) * 500_000
    return c


def test_skips_before_the_first_record_are_not_missing_records():
    # the first wake-up skipped deadlines 0..6; later 2 more skipped between 9 and 12
    c = cycles_with([7, 8, 9, 12, 13], [7, 7, 7, 9, 9])
    r = controller_metrics(c, [], None)
    assert r["overruns"] == 9 and r["missing_cycles"] == 0


def test_a_record_missing_from_the_log_is_counted():
    c = cycles_with([7, 8, 10, 11], [7, 7, 7, 7])           # cycle 9 ran, its record is gone
    assert controller_metrics(c, [], None)["missing_cycles"] == 1
