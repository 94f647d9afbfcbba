"""Session metrics from the logs alone (the controller's MCAP and the emulator's truth).

Tracking is judged on the truth: the true cutting edge (the tip less the tool holder's
deflection; the tip itself when the holder is rigid) at every substep node while the
schedule plays (RUNNING, from its first sample to its last), against r(t − t_start)
recomputed from the configuration in the log's metadata. The measured error (sensor −
reference at the samples) is reported beside it. Timing statistics come from the per-cycle
records.
"""

from __future__ import annotations

import tomllib

import numpy as np

from rtctl.config import config_from_dict
from rtctl.config.schema import Config
from rtctl.design.reference import periodic_window_s, reference_m
from rtctl.recording.record import LoopState

_RUNNING = int(LoopState.RUNNING)
_FAULT = int(LoopState.FAULT)


def log_config(meta: dict) -> Config | None:
    """The configuration stored in a log's metadata (None if absent or unreadable)."""
    toml = meta.get("config", {}).get("toml", "")
    if not toml:
        return None
    try:
        return config_from_dict(tomllib.loads(toml))
    except (tomllib.TOMLDecodeError, ValueError):
        return None


def _stats_us(values_ns: np.ndarray) -> dict:
    if values_ns.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    v = values_ns.astype(float) / 1e3
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max())}


def running_window_ns(cycles: np.ndarray) -> tuple[int, int] | None:
    """(t_start, t_last) of the RUNNING records (schedule index 0 and the last played)."""
    run = cycles[cycles["state"] == _RUNNING]
    if run.size == 0:
        return None
    start = run[run["schedule_index"] == 0]
    t0 = int(start["t_ns"][0]) if start.size else int(run["t_ns"][0])
    return t0, int(run["t_ns"][-1])


def controller_metrics(cycles: np.ndarray, events: list, cfg: Config | None) -> dict:
    """Timing, limits, faults and measured tracking from the controller's records."""
    out: dict = {"cycles": int(cycles.size)}
    if cycles.size == 0:
        return out
    t = cycles["t_ns"]
    span_s = (int(t[-1]) - int(t[0])) * 1e-9
    out["duration_s"] = span_s
    out["rate_hz"] = (cycles.size - 1) / span_s if span_s > 0 else 0.0
    out["overruns"] = int(cycles["overruns"][-1])
    out["dropped_records"] = int(cycles["dropped_records"][-1])
    gaps = np.diff(cycles["cycle"]) - 1
    out["missing_cycles"] = int(np.sum(gaps[gaps > 0])) - (out["overruns"]      # skips before
                                                           - int(cycles["overruns"][0]))  # rec 0
    out["lateness_us"] = _stats_us(cycles["lateness_ns"])
    out["compute_us"] = _stats_us(cycles["compute_ns"])
    cur = cycles["current_cmd_A"]
    out["peak_current_A"] = float(np.max(np.abs(cur)))
    out["limit_violations"] = _limit_violations(cycles, cfg)
    run = cycles[cycles["state"] == _RUNNING]
    e = run["position_meas_m"] - run["position_ref_m"]
    out["measured_rms_error_m"] = float(np.sqrt(np.mean(e * e))) if e.size else None
    out["final_state"] = LoopState(int(cycles["state"][-1])).name
    out["faults"] = [{"t_s": ev.t_ns * 1e-9, "kind": ev.cause, "code": ev.cause_code}
                     for ev in events if int(ev.to_state) == _FAULT]
    out["transitions"] = [{"t_s": ev.t_ns * 1e-9, "from": _name(ev.from_state),
                           "to": _name(ev.to_state), "cause": ev.cause} for ev in events]
    return out


def _name(state) -> str:
    try:
        return LoopState(int(state)).name
    except ValueError:
        return str(int(state))


def _limit_violations(cycles: np.ndarray, cfg: Config | None) -> int:
    """Commands beyond the current limit or the slew limit, checked independently."""
    if cfg is None:
        return 0
    cur = cycles["current_cmd_A"]
    lim = cfg.actuator.current_limit_A * (1 + 1e-9)
    dt = np.diff(cycles["t_ns"]).astype(float) * 1e-9
    steps = np.abs(np.diff(cur))
    slew = cfg.actuator.slew_limit_A_per_s * dt * (1 + 1e-9) + 1e-12
    return int(np.sum(np.abs(cur) > lim) + np.sum(steps > slew))


def truth_metrics(truth: np.ndarray, window_ns: tuple[int, int] | None,
                  cfg: Config | None) -> dict:
    """Truth intersample error over the schedule window and per complete revolution."""
    out: dict = {"truth_rms_error_m": None, "truth_max_error_m": None,
                 "revolution_rms_error_m": []}
    if window_ns is None or cfg is None or truth.size == 0:
        return out
    t0, t1 = window_ns
    sel = (truth["t_ns"] >= t0) & (truth["t_ns"] <= t1)
    tt = (truth["t_ns"][sel] - t0) * 1e-9
    r = reference_m(cfg.reference, tt)
    e = truth["cutting_edge_m"][sel] - r          # the edge cuts the part, not the tip
    if e.size == 0:
        return out
    out["truth_rms_error_m"] = float(np.sqrt(np.mean(e * e)))
    out["truth_max_error_m"] = float(np.max(np.abs(e)))
    e_tip = truth["tip_m"][sel] - r                # where the sensor looks
    out["truth_tip_rms_error_m"] = float(np.sqrt(np.mean(e_tip * e_tip)))
    out["truth_peak_current_A"] = float(np.max(np.abs(truth["current_A"])))
    out["revolution_rms_error_m"] = revolution_rms(tt, e, cfg)
    return out


def revolution_rms(t_s: np.ndarray, e_m: np.ndarray, cfg: Config) -> list[float]:
    """RMS error of each complete revolution inside the periodic part, in order."""
    if cfg.reference.kind != "machining":
        return []
    rev = 60.0 / cfg.reference.rpm
    lo, hi = periodic_window_s(cfg.reference)
    out = []
    k = 0
    while lo + (k + 1) * rev <= min(hi, t_s[-1]) + 1e-12:
        a, b = lo + k * rev, lo + (k + 1) * rev
        m = (t_s >= a) & (t_s < b)
        if np.any(m):
            out.append(float(np.sqrt(np.mean(e_m[m] ** 2))))
        k += 1
    return out
