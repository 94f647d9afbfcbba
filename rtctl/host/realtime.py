"""Optional realtime settings for the loop's process (from `[loop]`); each may fail alone."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os

from rtctl.config.schema import LoopConfig

MCL_CURRENT, MCL_FUTURE = 1, 2


def apply_realtime_settings(loop: LoopConfig) -> list[str]:
    """Apply SCHED_FIFO, CPU affinity, mlockall and gc.freeze as configured.

    Returns one note per setting tried ("sched_fifo 50: ok", "mlockall: failed (...)"), so the
    daemon can report what it got without failing on a machine that refuses one of them.
    """
    notes = []
    if loop.cpu >= 0:
        try:
            os.sched_setaffinity(0, {loop.cpu})
            notes.append(f"cpu affinity {loop.cpu}: ok")
        except OSError as e:
            notes.append(f"cpu affinity {loop.cpu}: failed ({e.strerror})")
    if loop.sched_fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(loop.priority))
            notes.append(f"sched_fifo {loop.priority}: ok")
        except (OSError, AttributeError) as e:
            notes.append(f"sched_fifo {loop.priority}: failed ({e})")
    if loop.mlockall:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            notes.append("mlockall: ok")
        else:
            notes.append(f"mlockall: failed ({os.strerror(ctypes.get_errno())})")
    if loop.gc_freeze:
        gc.collect()
        gc.freeze()
        gc.disable()
        notes.append("gc: frozen, disabled in the loop")
    return notes


def restore_gc(loop: LoopConfig) -> None:
    if loop.gc_freeze:
        gc.enable()
        gc.unfreeze()
