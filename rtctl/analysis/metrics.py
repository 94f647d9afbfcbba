"""Session metrics from the logs alone (the controller's MCAP and the emulator's truth).

Tracking is judged on the truth: the error of the *part's surface*. The true cutting edge
(the tip less the tool holder's deflection; the tip itself when the holder is rigid), less the
part's runout against the tool (the truth's `runout_m`, ρ cos(θ + φ0)), at every substep node
while the schedule plays (RUNNING, from its first sample to its last), against the part
r(φ, t) = `rtctl.design.reference.reference_at_angle_m(ref, φ, t)` at the TRUE spindle angle
θ of that node (the truth's `spindle_angle_rad` and `spindle_revolution`),
recomputed from the configuration in the log's metadata:

    e = edge − ρ cos(θ + φ0) − r(θ − θ_0, t − t_0)      (`part_frame`).

Where the part starts (θ_0, t_0): when the controller plays the schedule by the angle
(reference.sync = "angle"), at the first index crossing at or after the schedule's start, as
the angle-synchronous loop counts it (before it r is the rest position; the ramp-out begins
at the first index crossing at or after duration_s − ramp_s of part time, as
`rtctl.design.periodic` plays it); when it plays it by time (reference.sync = "time"), at the
schedule's start t_start with the angle there (such a controller has no encoder: its part
starts where it starts). Under an ideal spindle and time sync θ − θ_0 = ω0 (t − t_start) and
the error is the time-indexed one, r(t − t_start). Logs without the
spindle's fields (older logs, writers without a spindle) and the paper's profile (a function
of time) are judged against r(t − t_start). `revolution_rms_error_m`: one entry per complete
revolution inside the profile's periodic window (`revolution_phase_rad`: index to index
under angle sync). The measured error (sensor − reference at the samples) is reported beside
it. Timing statistics come from the per-cycle records.
"""

from __future__ import annotations

import tomllib
from typing import NamedTuple

import numpy as np

from rtctl.config import config_from_dict
from rtctl.config.schema import Config
from rtctl.design.reference import periodic_window_s, reference_at_angle_m, reference_m
from rtctl.recording.record import LoopState
from rtctl.recording.truth_format import has_spindle, spindle_angle_from_start_rad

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
    """(t_start, t_last) of the RUNNING records (schedule index 0 and the last played), at
    their cycles' deadlines (the record's time less its lateness): the schedule's sample j
    belongs to the deadline t0 + (k_start + j)·Δt, whenever the loop woke for it (in realtime
    the first cycles after a start wake a few hundred µs late)."""
    run = cycles[cycles["state"] == _RUNNING]
    if run.size == 0:
        return None
    deadline = run["t_ns"] - run["lateness_ns"]
    start = np.nonzero(run["schedule_index"] == 0)[0]
    t0 = int(deadline[start[0]]) if start.size else int(deadline[0])
    return t0, int(deadline[-1])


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


def by_angle(truth: np.ndarray, cfg: Config) -> bool:
    """The part is judged at the true spindle angle: the log has the spindle's fields and
    the profile is a function of angle (not the paper's)."""
    return cfg.reference.kind != "paper" and has_spindle(truth)


def angle_sync(cfg: Config) -> bool:
    """The controller plays the schedule by the spindle's angle (reference.sync = "angle")."""
    return bool(getattr(cfg.reference, "by_angle", False))


def part_frame(truth: np.ndarray, t0_ns: int, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """(φ, t_part) of each record: the part's angle (rad) and time (s) since its start.

    sync = "time": φ = θ − θ(t0), t_part = t − t0 (the schedule's start). sync = "angle", as
    the angle-synchronous loop plays the part (`rtctl.runtime` counts φ from the first index
    at or after the schedule's start and holds the rest row before it): the part starts at
    that index, θ_0 = 2π ⌈θ(t0)/2π⌉ at t_0; φ = θ − θ_0, t_part = t − t_0 (negative before
    it, where r is the rest position). φ then counts the revolutions since the part's start
    (a sectioned polar part's feed z = feed·φ/2π)."""
    theta = spindle_angle_from_start_rad(truth)
    t = truth["t_ns"].astype(float)
    at_start = float(np.interp(float(t0_ns), t, theta)) if t.size > 1 else float(theta[0])
    if not angle_sync(cfg):
        return theta - at_start, (truth["t_ns"] - t0_ns) * 1e-9
    theta0 = 2.0 * np.pi * np.ceil(at_start / (2.0 * np.pi) - 1e-9)
    t_index_ns = _time_at_angle_ns(theta, t, theta0)
    if t_index_ns is None:               # never reached: the part never started
        t_index_ns = float(t[-1]) + 1.0
    return theta - theta0, (t - t_index_ns) * 1e-9


def _time_at_angle_ns(theta: np.ndarray, t_ns: np.ndarray, target: float) -> float | None:
    """When θ first reaches `target` (linear between records), None if it never does."""
    after = np.flatnonzero(theta >= target)
    if after.size == 0:
        return None
    i = int(after[0])
    if i == 0:
        return float(t_ns[0])
    f = (target - theta[i - 1]) / (theta[i] - theta[i - 1])
    return float(t_ns[i - 1] + f * (t_ns[i] - t_ns[i - 1]))


def part_angle_rad(truth: np.ndarray, t0_ns: int, cfg: Config) -> np.ndarray:
    """φ of `part_frame`: the part's angle since its start (rad)."""
    return part_frame(truth, t0_ns, cfg)[0]


def ramp_out_start_s(phi_rad: np.ndarray, t_s: np.ndarray, cfg: Config) -> float | None:
    """When an angle-synchronous part's ramp-out began (s of part time): at the index of
    revolution K = ⌈(duration_s − ramp_s) · rpm/60⌉ of the part (the first index at or after
    duration_s − ramp_s at the nominal speed; the loop's rule, fixed by the configuration);
    after the log's end when it ends before that crossing; None (the time schedule's
    duration_s − ramp_s) under time sync."""
    ref = cfg.reference
    if not angle_sync(cfg) or t_s.size < 2:
        return None
    t_star = ref.duration_s - ref.ramp_s
    beyond = float(t_s[-1]) + ref.ramp_s + 1.0          # not begun inside the log
    # the index of revolution K = ⌈t* · rpm/60⌉ of the part, as the loop plays it
    # (rtctl.design.playback.ramp_out_index_rad): fixed by the configuration
    phi_o = 2.0 * np.pi * np.ceil(t_star * ref.rpm / 60.0 - 1e-9)
    found = _time_at_angle_ns(phi_rad, t_s, phi_o)
    return beyond if found is None else float(found)


class Judged(NamedTuple):
    """The records the part is judged on and, for each, its error, r, and (with the spindle's
    angle; None otherwise) the part's angle φ and time t_part (`part_frame`)."""
    records: np.ndarray
    error_m: np.ndarray
    reference_m: np.ndarray
    phi_rad: np.ndarray | None
    t_part_s: np.ndarray | None


def judged(truth: np.ndarray, window_ns: tuple[int, int], cfg: Config) -> Judged:
    """The schedule's window of the truth, judged (`part_error_m`); under angle sync from the
    part's start on (the index crossing that starts it: before it the tool waits at rest and
    there is no machined surface yet)."""
    t0, t1 = window_ns
    sel = truth[(truth["t_ns"] >= t0) & (truth["t_ns"] <= t1)]
    e, r = part_error_m(sel, t0, cfg)
    if sel.size == 0 or not by_angle(sel, cfg):
        return Judged(sel, e, r, None, None)
    phi, tt = part_frame(sel, t0, cfg)
    if angle_sync(cfg):
        keep = tt >= -1e-12
        return Judged(sel[keep], e[keep], r[keep], phi[keep], tt[keep])
    return Judged(sel, e, r, phi, tt)


def part_error_m(truth: np.ndarray, t0_ns: int, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """(e, r): the part's surface error (m) of each record and the part's r there (module
    docstring); against r(t − t_start) when the log cannot tell the angle."""
    if by_angle(truth, cfg):
        phi, tt = part_frame(truth, t0_ns, cfg)
        r = reference_at_angle_m(cfg.reference, phi, tt,
                                 ramp_out_start_s=ramp_out_start_s(phi, tt, cfg))
        return truth["cutting_edge_m"] - truth["runout_m"] - r, r
    r = reference_m(cfg.reference, (truth["t_ns"] - t0_ns) * 1e-9)
    return truth["cutting_edge_m"] - truth["runout_m"] - r, r


def spindle_rpm(truth: np.ndarray, window_ns: tuple[int, int] | None = None) -> dict | None:
    """{min, max, mean} of the true spindle speed (rev/min) over the window (the whole log
    without one): min and max of the speed at the substep nodes, mean = the angle turned over
    the time it took. None when the log has no spindle."""
    if window_ns is not None:
        truth = truth[(truth["t_ns"] >= window_ns[0]) & (truth["t_ns"] <= window_ns[1])]
    if truth.size < 2 or not has_spindle(truth):
        return None
    to_rpm = 60.0 / (2.0 * np.pi)
    w = truth["spindle_speed_rad_per_s"]
    theta = spindle_angle_from_start_rad(truth)
    span_s = (int(truth["t_ns"][-1]) - int(truth["t_ns"][0])) * 1e-9
    return {"min": float(w.min() * to_rpm), "max": float(w.max() * to_rpm),
            "mean": float((theta[-1] - theta[0]) / span_s * to_rpm)}


def truth_metrics(truth: np.ndarray, window_ns: tuple[int, int] | None,
                  cfg: Config | None) -> dict:
    """The part's surface error over the schedule window and per complete encoder
    revolution, and the spindle's speed (module docstring)."""
    out: dict = {"truth_rms_error_m": None, "truth_max_error_m": None,
                 "revolution_rms_error_m": []}
    if window_ns is None or cfg is None or truth.size == 0:
        return out
    t0 = window_ns[0]
    sel, e, r, phi, tt = judged(truth, window_ns, cfg)  # the edge cuts the part, not the tip
    if sel.size == 0:
        return out
    out["truth_rms_error_m"] = float(np.sqrt(np.mean(e * e)))
    out["truth_max_error_m"] = float(np.max(np.abs(e)))
    e_tip = sel["tip_m"] - sel["runout_m"] - r     # where the sensor looks
    out["truth_tip_rms_error_m"] = float(np.sqrt(np.mean(e_tip * e_tip)))
    out["truth_peak_current_A"] = float(np.max(np.abs(truth["current_A"])))
    if phi is not None:
        out["revolution_rms_error_m"] = angle_revolution_rms(
            tt, revolution_phase_rad(phi, tt, cfg), e, cfg)
    else:
        out["revolution_rms_error_m"] = revolution_rms((sel["t_ns"] - t0) * 1e-9, e, cfg)
    out["spindle_rpm"] = spindle_rpm(sel)
    return out


def revolution_phase_rad(phi_rad: np.ndarray, t_s: np.ndarray, cfg: Config) -> np.ndarray:
    """The angle whose multiples of 2π bound the reported revolutions, from the part's frame
    (`part_frame`): φ itself under reference.sync = "angle" (index to index: φ counts from an
    index), or the angle turned since the periodic window's start under sync = "time" (whose
    controller has no index: under an ideal spindle these are the nominal revolutions from the
    window's start, as in a log without the spindle)."""
    if angle_sync(cfg):
        return phi_rad
    lo, _ = periodic_window_s(cfg.reference)
    return phi_rad - float(np.interp(lo, t_s, phi_rad))


def angle_revolution_rms(t_s: np.ndarray, phase_rad: np.ndarray, e_m: np.ndarray,
                         cfg: Config) -> list[float]:
    """RMS error of each complete revolution of `phase_rad` (records from one multiple of 2π
    to the next; a record on a boundary, within 1e-9 of a revolution, opens the next one)
    that starts inside the profile's periodic window and ends by its end, in order."""
    if t_s.size < 2:
        return []
    lo, hi = periodic_window_s(cfg.reference)
    end = min(hi, float(t_s[-1])) + 1e-12
    revolution = np.floor(phase_rad / (2.0 * np.pi) + 1e-9)
    starts = np.flatnonzero(np.diff(revolution)) + 1      # first record of each revolution
    out = []
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        if t_s[a] >= lo - 1e-12 and t_s[b] <= end:
            out.append(float(np.sqrt(np.mean(e_m[a:b] ** 2))))
    return out


def revolution_rms(t_s: np.ndarray, e_m: np.ndarray, cfg: Config) -> list[float]:
    """RMS error of each complete revolution inside the periodic part, in order (a log
    without the spindle's angle: revolutions of the nominal speed from the window's start)."""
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


#: Angle bins of the revolution × angle map (5° each, a piston lathe's polar table step).
ANGLE_BINS = 72


def revolution_angle_map(truth: np.ndarray, window_ns: tuple[int, int], cfg: Config,
                         bins: int = ANGLE_BINS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(revolutions, angle bin centres (rad), mean part error (m) per revolution and bin):
    what a machinist reads, one row per revolution of `revolution_phase_rad` (index to index
    under angle sync), one column per angle bin of the part's angle; NaN where a bin has no
    sample. Empty arrays when the log cannot tell the angle."""
    sel, e, _, phi, tt = judged(truth, window_ns, cfg)
    if sel.size < 2 or phi is None:
        return np.zeros(0), np.zeros(0), np.zeros((0, 0))
    rev = np.floor(revolution_phase_rad(phi, tt, cfg) / (2.0 * np.pi) + 1e-9).astype(np.int64)
    angle = np.mod(phi, 2.0 * np.pi)
    col = np.minimum((angle * (bins / (2.0 * np.pi))).astype(np.int64), bins - 1)
    revs = np.arange(rev.min(), rev.max() + 1)
    row = rev - revs[0]
    total = np.zeros((revs.size, bins))
    count = np.zeros((revs.size, bins))
    np.add.at(total, (row, col), e)
    np.add.at(count, (row, col), 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / count, np.nan)
    centres = (np.arange(bins) + 0.5) * (2.0 * np.pi / bins)
    return revs, centres, mean


def sync_truth_offset_ns(truth: np.ndarray, cycles: np.ndarray, cfg: Config | None) -> int:
    """What to add to a sync-mode truth log's times to put them on the controller's clock.

    In sync mode (`can.sync`) the emulator is woken by each SYNC and advances its physics one
    period per SYNC on its own node clock, so its times are the controller's only up to a
    constant: node period n begins at SYNC n, which the controller sent at its deadline
    t0 + n·Δt (cycle n; both count from their first SYNC). The offset is the median over the
    cycles both logs hold of (deadline of cycle n) − (time of truth node (n, substep 0)): 0 in
    lockstep, the emulator's start-to-first-SYNC wait in a realtime session. 0 when not in sync
    mode (the two share the host's clock then) or when the logs hold no common cycle."""
    if cfg is None or not cfg.can.sync or truth.size == 0 or cycles.size == 0:
        return 0
    first = truth[truth["substep"] == 0]
    if first.size == 0:
        return 0
    deadline = cycles["t_ns"] - cycles["lateness_ns"]
    k = cycles["cycle"]
    common, ic, it = np.intersect1d(k, first["cycle"], return_indices=True)
    if common.size == 0:
        return 0
    return int(np.median(deadline[ic] - first["t_ns"][it]))


def on_controller_clock(truth: np.ndarray, cycles: np.ndarray, cfg: Config | None) -> np.ndarray:
    """The truth with its times on the controller's clock (`sync_truth_offset_ns`)."""
    off = sync_truth_offset_ns(truth, cycles, cfg)
    if off == 0:
        return truth
    out = truth.copy()
    out["t_ns"] += off
    return out
