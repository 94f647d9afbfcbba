"""What the fit reads from a session: field u_0..u_T and measured tip y_0..y_T, by segment.

From the controller's MCAP alone (`rtctl.recording.reader.read_session`), the RUNNING
records j = 0..T: the record at schedule index j holds the measurement y_j (tip at t_j) and
the setpoint for t_{j+1} (`field_A_per_m`, after the limits), so u_{j+1} = field_j and
u_0 = 0 (the ARMED command). The segments come from the excitation schedule saved beside the
log (`excitation.schedule`, its content hash equal to the log's schedule hash); a log without
one is one segment, its last VALIDATION_FRACTION held out.

Refused (DataError, exit 65, naming the segment and why): a truncated log, records the
recorder dropped, a fault (with its cause), a field the limits clamped (saturated), a tip
outside the safety envelope, samples without a fresh sensor frame, and a log without
excitation (no RUNNING part, or a segment whose field is flat).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.analysis.metrics import log_config
from rtctl.config import Config
from rtctl.design.schedule import ScheduleError, load_schedule
from rtctl.identify.excitation import Segment
from rtctl.recording.reader import CONTROLLER_LOG, LogError, read_session
from rtctl.recording.record import FLAG_SENSOR_FRESH, LoopState

#: Schedule file of the excitation, saved in the session folder.
EXCITATION_FILE = "excitation.schedule"
#: Without an excitation schedule: the last fraction of the run is the validation segment.
VALIDATION_FRACTION = 0.2
#: A segment whose field's standard deviation is below this fraction of the current limit's
#: field has no excitation.
FLAT_FRACTION = 1e-3
#: Relative tolerance between the scheduled and the commanded field (above: clamped).
CLAMP_TOLERANCE = 1e-6


class DataError(ValueError):
    """A log the fit cannot use; the message says which segment and why."""

    exit_code = 65


@dataclass(frozen=True)
class FitData:
    """Samples j = 0..T of one session and what they came from."""
    u_A_per_m: np.ndarray
    y_m: np.ndarray
    segments: tuple[Segment, ...]
    log_path: Path
    log_sha256: str
    schedule_hash: str
    config: Config
    dt_s: float

    def mask(self, validation: bool) -> np.ndarray:
        """Samples of the validation (or the training) segments."""
        m = np.zeros(self.y_m.size, dtype=bool)
        for s in self.segments:
            if s.validation == validation:
                m[s.start:s.stop] = True
        return m


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def controller_log_path(path: str | Path) -> Path:
    """The controller MCAP of a session folder or file."""
    p = Path(path)
    return p / CONTROLLER_LOG if p.is_dir() else p


def _segment_of(segments, j: int) -> str:
    """Where sample j lies: "segment X", "the join after X" or "the lead-in before X"."""
    prev = None
    for s in segments:
        if s.start <= j < s.stop:
            return f"segment {s.name}"
        if j < s.start:
            return f"the join after {prev.name}" if prev else f"the lead-in before {s.name}"
        prev = s
    return f"the tail after {prev.name}" if prev else "the session"


def _segments(log_path: Path, schedule_hash: str, steps: int) -> tuple[Segment, ...]:
    sched_path = log_path.parent / EXCITATION_FILE
    if sched_path.is_file():
        try:
            sched = load_schedule(sched_path)
        except ScheduleError as e:
            raise DataError(f"{sched_path}: {e}") from None
        if sched.content_hash == schedule_hash and "excitation" in sched.meta:
            return tuple(Segment(**s) for s in sched.meta["excitation"]["segments"])
    cut = int(round((1.0 - VALIDATION_FRACTION) * (steps + 1)))
    return (Segment("run", 0, cut), Segment("validation", cut, steps + 1, True))


def load_fit_data(path: str | Path) -> FitData:
    """Read and check one session's controller log (a file or its session folder)."""
    log_path = controller_log_path(path)
    if not log_path.is_file():
        raise DataError(f"{log_path}: no such controller log")
    try:
        log = read_session(log_path)
    except LogError as e:
        raise DataError(f"{log_path}: unreadable log ({e})") from None
    cfg = log_config(log.meta)
    if cfg is None:
        raise DataError(f"{log_path}: the log holds no configuration; record it with "
                        f"`rtctl identify` or `rtctl sim`")
    if not log.complete:
        raise DataError(f"{log_path}: the log is truncated (recover it with `rtctl log "
                        f"recover`, then identify from a complete session)")
    c = log.cycles
    run = c[c["schedule_index"] >= 0]
    if run.size < 10:
        raise DataError(f"{log_path}: no excitation: the loop never ran a schedule (no "
                        f"RUNNING records)")
    j = run["schedule_index"].astype(np.int64)
    steps = int(j.max())
    session = log.meta.get("session", {})
    schedule_hash = session.get("schedule_hash", "")
    segments = _segments(log_path, schedule_hash, steps)
    _check_records(log_path, c, run, j, segments, cfg, log.events)
    u = np.concatenate([[0.0], run["field_A_per_m"][:-1].astype(float)])
    y = run["position_meas_m"].astype(float)
    _check_excitation(log_path, u, segments, cfg)
    return FitData(u, y, segments, log_path, file_sha256(log_path), schedule_hash, cfg,
                   cfg.dt_s)


def _check_records(log_path, c, run, j, segments, cfg, events) -> None:
    where = str(log_path)
    faulted = np.flatnonzero((run["state"] == LoopState.FAULT) | (run["fault_flags"] != 0))
    if faulted.size or np.any(c["state"] == LoopState.FAULT):
        k = int(j[faulted[0]]) if faulted.size else int(j.max())
        cause = next((e.cause for e in events if e.to_state == LoopState.FAULT), "fault")
        raise DataError(f"{where}: the session faulted in {_segment_of(segments, k)} "
                        f"({cause}): the data after it are not the excitation's")
    dropped = int(c["dropped_records"].max()) if c.size else 0
    if dropped:
        raise DataError(f"{where}: the recorder dropped {dropped} records: samples are "
                        f"missing; record the excitation again")
    gaps = np.flatnonzero(np.diff(j) != 1)
    if j[0] != 0 or gaps.size:
        at = int(j[gaps[0]]) + 1 if gaps.size else 0
        raise DataError(f"{where}: dropped samples in {_segment_of(segments, at)} "
                        f"(schedule index {at}: skipped cycles); record the excitation "
                        f"again on a quieter machine")
    stale = np.flatnonzero((run["flags"] & FLAG_SENSOR_FRESH) == 0)
    if stale.size:
        k = int(j[stale[0]])
        raise DataError(f"{where}: dropped samples in {_segment_of(segments, k)}: "
                        f"{stale.size} cycles had no fresh sensor frame (first at schedule "
                        f"index {k})")
    live = j < j.max()
    cmd, sched = run["field_A_per_m"][live], run["u_star_A_per_m"][live]
    clamp = np.flatnonzero(np.abs(cmd - sched) > CLAMP_TOLERANCE * np.maximum(np.abs(sched),
                                                                              1.0))
    if clamp.size:
        k = int(j[live][clamp[0]])
        raise DataError(f"{where}: saturated in {_segment_of(segments, k)}: the "
                        f"current or slew limit clamped {clamp.size} commands; lower the "
                        f"excitation or raise actuator.current_limit_A / slew_limit_A_per_s")
    s = cfg.safety
    y = run["position_meas_m"]
    out = np.flatnonzero((y < s.envelope_min_m) | (y > s.envelope_max_m))
    if out.size:
        k = int(j[out[0]])
        raise DataError(f"{where}: saturated in {_segment_of(segments, k)}: the tip "
                        f"left the safety envelope")


def _check_excitation(log_path, u, segments, cfg) -> None:
    flat = FLAT_FRACTION * cfg.actuator.current_limit_A * cfg.actuator.turns_per_m
    for s in segments:
        seg = u[s.start:s.stop]
        if seg.size < 2 or float(np.std(seg)) < flat:
            raise DataError(f"{log_path}: no excitation in segment {s.name}: the field is "
                            f"flat (std {float(np.std(seg)) if seg.size else 0.0:.3g} A/m); "
                            f"record `rtctl identify`'s excitation")
