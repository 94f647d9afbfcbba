"""The metrics of one opened log, with the key names of ``rtctl sim --json``.

The numbers come from ``rtctl.analysis.metrics`` (``controller_metrics``, ``truth_metrics``,
``running_window_ns``, ``log_config``), so ``rtctl inspect`` on a session folder reports what
``rtctl sim`` reported when it wrote it. Every report has the same keys whatever the kind;
what a kind cannot tell is ``None`` (timing of a truth log) or empty (its transitions).

A lone truth log has no schedule start time, so its tracking error is ``None``; its faults
are the onsets of the injected-fault bits in ``fault_mask`` (``rtctl.config.FAULT_KINDS``).
"""

from __future__ import annotations

import numpy as np

from rtctl.analysis.metrics import (
    controller_metrics,
    log_config,
    on_controller_clock,
    running_window_ns,
    truth_metrics,
)
from rtctl.config import FAULT_KINDS
from rtctl.logtools.source import CONTROLLER, SESSION, TRUTH, LoadedLog

__all__ = ["empty_report", "log_report", "truth_log_metrics"]


def empty_report() -> dict:
    """Every report key, with its 'nothing known' value."""
    return {
        "cycles": 0, "duration_s": None, "rate_hz": None, "overruns": None,
        "missing_cycles": None, "dropped_records": None, "lateness_us": None,
        "compute_us": None, "peak_current_A": None, "limit_violations": None,
        "measured_rms_error_m": None, "truth_rms_error_m": None, "truth_max_error_m": None,
        "truth_peak_current_A": None, "revolution_rms_error_m": [], "final_state": None,
        "faults": [], "transitions": [], "controller": "", "truth_records": 0,
        "scenario": "", "spindle_rpm": None,
    }


def truth_log_metrics(truth: np.ndarray) -> dict:
    """Cycles, span, rate, peak currents and injected-fault onsets of a lone truth log.

    Cycle start times are the substep-0 samples; ``peak_current_A`` is the commanded current
    (as for a controller log), ``truth_peak_current_A`` the amplifier output.
    """
    if truth.size == 0:
        return {}
    starts = truth["t_ns"][truth["substep"] == 0]
    n = int(np.unique(truth["cycle"]).size)
    span_s = (int(starts[-1]) - int(starts[0])) * 1e-9 if starts.size else 0.0
    return {
        "cycles": n, "duration_s": span_s,
        "rate_hz": (starts.size - 1) / span_s if span_s > 0 else 0.0,
        "peak_current_A": float(np.max(np.abs(truth["current_cmd_A"]))),
        "truth_peak_current_A": float(np.max(np.abs(truth["current_A"]))),
        "faults": fault_onsets(truth["t_ns"], truth["fault_mask"]),
    }


def fault_onsets(t_ns: np.ndarray, mask: np.ndarray) -> list[dict]:
    """``[{t_s, kind, code}]`` for every 0 -> 1 edge of each fault bit, in time order.

    ``code`` is the bit's mask value ``1 << i``; a bit set in the first sample counts as an
    onset at that sample.
    """
    mask = mask.astype(np.uint32)
    prev = np.concatenate([[np.uint32(0)], mask[:-1]])
    rising = mask & ~prev
    out = []
    for i, kind in enumerate(FAULT_KINDS):
        for j in np.flatnonzero(rising & np.uint32(1 << i)):
            out.append({"t_s": int(t_ns[j]) * 1e-9, "kind": kind, "code": 1 << i})
    return sorted(out, key=lambda f: f["t_s"])


def _notes(log: LoadedLog, has_window: bool) -> list[str]:
    notes = []
    for f in log.files:
        if not f.complete:
            notes.append(f"{f.path}: cut short ({f.error}); read {f.records} records, "
                         f"{f.readable_bytes} of {f.size_bytes} bytes")
    if log.kind == TRUTH:
        notes.append("truth tracking error needs the controller log (schedule start time)")
    elif log.kind == SESSION and not has_window:
        notes.append("the controller never ran the schedule; no truth tracking error")
    return notes


def _start_s(log: LoadedLog) -> float | None:
    """Loop-clock time of the first record [s] (the origin of the ``t_s`` values' clock)."""
    firsts = [int(a["t_ns"][0]) for a in (log.cycles, log.truth) if a.size]
    return min(firsts) * 1e-9 if firsts else None


def log_report(log: LoadedLog) -> dict:
    """The report of one opened log (see the module docstring for the keys' meaning)."""
    cfg = log_config(log.meta)
    out = empty_report()
    window = running_window_ns(log.cycles) if log.cycles.size else None
    if log.kind in (CONTROLLER, SESSION):
        out.update(controller_metrics(log.cycles, log.events, cfg))
    if log.kind in (TRUTH, SESSION) and log.truth.size:
        truth = on_controller_clock(log.truth, log.cycles, cfg) if log.kind == SESSION else (
            log.truth)
        out.update(truth_metrics(truth, window, cfg))
    if log.kind == TRUTH:
        out.update(truth_log_metrics(log.truth))
    if log.truth.size and out["truth_peak_current_A"] is None:
        out["truth_peak_current_A"] = float(np.max(np.abs(log.truth["current_A"])))
    out.update(
        kind=log.kind, path=str(log.path), complete=log.complete,
        controller=(log.meta.get("session", {}).get("controller")
                    or log.meta.get("plant_sim", {}).get("controller", "")),
        truth_records=int(log.truth.size),
        scenario=cfg.plant_sim.scenario if cfg is not None else "",
        schedule_hash=log.meta.get("session", {}).get("schedule_hash", ""),
        start_s=_start_s(log),
        files=[f.as_dict() for f in log.files],
        has_config=cfg is not None,
        notes=_notes(log, window is not None),
    )
    return out
