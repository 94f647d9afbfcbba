"""A rerun recording of a log (controller, truth or session), built in numpy batches.

Timeline ``t``: the loop clock as a duration (what ``rr.set_time("t", duration=...)`` and the
live view of ``rtctl.recording.live`` use), so a replay and a live recording line up. Every
series goes out in one ``send_columns`` call, never per sample, so a 10-minute 2 kHz log
(1.2 M cycles, ~10 M truth samples) replays in seconds.

Entities (units in the first path component, errors are position − reference):

* ``position_um/{reference,measured,estimate}`` (controller), ``position_um/true_tip`` (truth)
* ``error_um/measured`` (controller), ``error_um/true`` (the part's surface error the report
  judges: the cutting edge less the runout against r at the true angle, or r(t − t_start) by
  time, over the schedule window; needs the controller log's start time and the configuration)
* ``field_A_per_m/{command,u_star,feedback}`` (controller), ``field_A_per_m/true`` (truth)
* ``current_A/command`` (controller), ``current_A/amplifier`` (truth)
* ``timing_us/{lateness,compute}`` (controller)
* ``hm_loop/truth`` - points (H [kA/m], M·s, 0), with the truth; a controller log alone gives
  ``hm_loop/estimate`` - (H command [kA/m], estimated tip [µm]·s, 0). The power of ten s puts
  both axes on a similar span (the 3-D view draws y up and keeps the aspect ratio; rerun's 2-D
  view draws y down). The view shows the last ``loop_window_s`` before the time cursor.
* ``events`` - text log of state transitions (controller) and injected-fault onsets (truth).

``every`` decimates: every n-th control cycle (``cycle % n == 0``, as the live view) and every
n-th truth sample.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.analysis.metrics import judged, log_config, on_controller_clock, running_window_ns
from rtctl.logtools.report import fault_onsets
from rtctl.logtools.source import LoadedLog
from rtctl.recording.live import (
    RerunSpec,
    analytics_off_env,
    default_config_home,
    spawn_loopback_viewer,
)
from rtctl.recording.record import LoopState

__all__ = ["LoopPoints", "ReplayData", "ReplayStats", "Series", "replay_blueprint", "replay_data",
           "send_replay"]

_CONTROLLER_SERIES: tuple[tuple[str, str, float], ...] = (
    ("position_um/reference", "position_ref_m", 1e6),
    ("position_um/measured", "position_meas_m", 1e6),
    ("position_um/estimate", "est_position_m", 1e6),
    ("field_A_per_m/command", "field_A_per_m", 1.0),
    ("field_A_per_m/u_star", "u_star_A_per_m", 1.0),
    ("field_A_per_m/feedback", "du_A_per_m", 1.0),
    ("current_A/command", "current_cmd_A", 1.0),
    ("timing_us/lateness", "lateness_ns", 1e-3),
    ("timing_us/compute", "compute_ns", 1e-3),
)
_TRUTH_SERIES: tuple[tuple[str, str, float], ...] = (
    ("position_um/true_tip", "tip_m", 1e6),
    ("field_A_per_m/true", "field_A_per_m", 1.0),
    ("current_A/amplifier", "current_A", 1.0),
)
#: Time-series views, top to bottom: (entity group, title).
_GROUPS = (("position_um", "tip position (µm)"), ("error_um", "error: position − reference (µm)"),
           ("field_A_per_m", "field (A/m)"), ("current_A", "current (A)"),
           ("timing_us", "loop timing (µs)"))


@dataclass(frozen=True)
class Series:
    """One scalar series: entity path, times [ns, loop clock] and values (entity's unit)."""

    entity: str
    t_ns: np.ndarray
    values: np.ndarray


@dataclass(frozen=True)
class LoopPoints:
    """The H-M (or field-position) loop as time-stamped 3-D points on the z = 0 plane.

    Attributes:
        entity: ``hm_loop/truth`` or ``hm_loop/estimate``.
        t_ns: times [ns].
        xyz: (n, 3) float32 positions: x, y·y_scale, 0.
        label: axis description for the view title.
    """

    entity: str
    t_ns: np.ndarray
    xyz: np.ndarray
    label: str


@dataclass(frozen=True)
class ReplayData:
    """Everything a replay sends, computed from a log without rerun."""

    series: tuple[Series, ...]
    loop: LoopPoints | None
    event_t_ns: np.ndarray
    event_text: tuple[str, ...]
    event_level: tuple[str, ...]


def _pow10_scale(x: np.ndarray, y: np.ndarray) -> float:
    """Power of ten s that brings span(y·s) near span(x) (1 if either span is zero)."""
    sx, sy = float(np.ptp(x)) if x.size else 0.0, float(np.ptp(y)) if y.size else 0.0
    if sx <= 0 or sy <= 0 or not math.isfinite(sx / sy):
        return 1.0
    return 10.0 ** round(math.log10(sx / sy))


def _loop_points(entity: str, t_ns, x, y, x_name: str, y_name: str, y_unit: float,
                 y_unit_name: str) -> LoopPoints:
    """Points (x, y·s, 0); ``y_unit`` converts y to ``y_unit_name`` before scaling."""
    y = y * y_unit
    s = _pow10_scale(x, y)
    xyz = np.zeros((x.size, 3), dtype=np.float32)
    xyz[:, 0], xyz[:, 1] = x, y * s
    scale = "" if s == 1.0 else f" × {s:g}"
    return LoopPoints(entity, t_ns, xyz, f"x: {x_name} (kA/m), y: {y_name} ({y_unit_name}){scale}")


def _true_error(truth: np.ndarray, log: LoadedLog) -> Series | None:
    """The part's surface error the report judges (`rtctl.analysis.metrics.judged`: the
    cutting edge less the runout against r at the true angle under angle sync, on the
    controller's clock), so the plot and `rtctl inspect` show the same figure."""
    cfg = log_config(log.meta)
    window = running_window_ns(log.cycles) if log.cycles.size else None
    if cfg is None or window is None:
        return None
    j = judged(on_controller_clock(truth, log.cycles, cfg), window, cfg)
    return Series("error_um/true", j.records["t_ns"], j.error_m * 1e6)


def _events(log: LoadedLog, truth: np.ndarray) -> tuple[np.ndarray, list[str], list[str]]:
    t, text, level = [], [], []
    for ev in log.events:
        to = int(ev.to_state)
        names = [_state_name(ev.from_state), _state_name(ev.to_state)]
        t.append(ev.t_ns)
        text.append(f"{names[0]} → {names[1]}" + (f": {ev.cause}" if ev.cause else ""))
        level.append("ERROR" if to == LoopState.FAULT else "INFO")
    if truth.size:
        for f in fault_onsets(truth["t_ns"], truth["fault_mask"]):
            t.append(int(round(f["t_s"] * 1e9)))
            text.append(f"plant_sim fault injected: {f['kind']}")
            level.append("WARN")
    order = np.argsort(np.asarray(t, dtype=np.int64), kind="stable")
    return (np.asarray(t, dtype=np.int64)[order], [text[i] for i in order],
            [level[i] for i in order])


def _state_name(state) -> str:
    try:
        return LoopState(int(state)).name
    except ValueError:
        return str(int(state))


def replay_data(log: LoadedLog, every: int = 1) -> ReplayData:
    """Series, loop points and events of ``log`` (see the module docstring)."""
    every = max(1, int(every))
    cycles = log.cycles[log.cycles["cycle"] % every == 0] if log.cycles.size else log.cycles
    truth = log.truth[::every]
    series: list[Series] = []
    if cycles.size:
        t = cycles["t_ns"]
        series += [Series(e, t, cycles[f].astype(np.float64) * k)
                   for e, f, k in _CONTROLLER_SERIES]
        series.append(Series("error_um/measured", t,
                             (cycles["position_meas_m"] - cycles["position_ref_m"]) * 1e6))
    loop = None
    if truth.size:
        t = truth["t_ns"]
        series += [Series(e, t, truth[f].astype(np.float64) * k) for e, f, k in _TRUTH_SERIES]
        err = _true_error(truth, log)
        if err is not None and err.t_ns.size:
            series.append(err)
        loop = _loop_points("hm_loop/truth", t, truth["field_A_per_m"] / 1e3,
                            truth["magnetization_A_per_m"], "H", "M", 1e-3, "kA/m")
    elif cycles.size:
        loop = _loop_points("hm_loop/estimate", cycles["t_ns"], cycles["field_A_per_m"] / 1e3,
                            cycles["est_position_m"], "H command", "estimated tip", 1e6, "µm")
    ev_t, ev_text, ev_level = _events(log, log.truth)
    return ReplayData(tuple(series), loop, ev_t, tuple(ev_text), tuple(ev_level))


def replay_blueprint(data: ReplayData, loop_window_s: float = 0.02):
    """Time series stacked on the left; the loop (3-D view, y up) and events on the right."""
    import rerun.blueprint as rrb

    present = {s.entity.split("/")[0] for s in data.series}
    plots = [rrb.TimeSeriesView(origin=f"/{g}", name=title) for g, title in _GROUPS
             if g in present]
    right = [rrb.TextLogView(origin="/events", name="events")]
    if data.loop is not None and data.loop.xyz.size:
        xyz = data.loop.xyz
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        c = (lo + hi) / 2
        dist = 1.6 * float(max(hi[0] - lo[0], hi[1] - lo[1], 1e-6))
        eye = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=(c[0], c[1], dist),
                                look_target=(c[0], c[1], 0.0), eye_up=(0.0, 1.0, 0.0))
        window = rrb.VisibleTimeRange(
            "t", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-loop_window_s),
            end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))
        name = ("H–M loop" if data.loop.entity.endswith("truth") else "field–position loop")
        right.insert(0, rrb.Spatial3DView(origin="/hm_loop", name=f"{name} — {data.loop.label}",
                                          eye_controls=eye, time_ranges=window))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*plots), rrb.Vertical(*right, row_shares=[3, 1][:len(right)]),
                       column_shares=[3, 2]),
        collapse_panels=True)


@dataclass(frozen=True)
class ReplayStats:
    """What was sent: rows per entity."""

    rows: dict[str, int]


def _open_stream(rr, spec: RerunSpec, application_id: str, blueprint):
    rec = rr.RecordingStream(application_id)
    if spec.kind == "save":
        rec.save(spec.arg, default_blueprint=blueprint)
    elif spec.kind == "spawn":
        spawn_loopback_viewer(rec, blueprint)
    elif spec.kind == "connect":
        rec.connect_grpc(spec.arg, default_blueprint=blueprint)
    else:
        raise ValueError(f"no replay output for spec kind {spec.kind!r}")
    return rec


def send_replay(log: LoadedLog, spec: RerunSpec, *, every: int = 1,
                loop_window_s: float = 0.02, application_id: str = "rtctl-replay",
                config_home: Path | None = None) -> ReplayStats:
    """Build the recording of ``log`` and send it where ``spec`` says (save/spawn/connect).

    Before rerun is imported, ``XDG_CONFIG_HOME`` is pointed at a private rerun config with
    analytics disabled (``rtctl.recording.live.analytics_off_env``; default
    ``default_config_home()``), as the recorder process does. Raises ``RuntimeError`` (and
    friends) from rerun when the output cannot be opened.
    """
    data = replay_data(log, every)
    os.environ.update(analytics_off_env(config_home or default_config_home()))
    import rerun as rr

    rec = _open_stream(rr, spec, application_id, replay_blueprint(data, loop_window_s))
    rows: dict[str, int] = {}
    try:
        rec.send_recording_name(str(log.path))
        for s in data.series:
            times = [rr.TimeColumn("t", duration=s.t_ns.astype("timedelta64[ns]"))]
            rec.send_columns(s.entity, indexes=times, columns=rr.Scalars.columns(scalars=s.values))
            rows[s.entity] = int(s.values.size)
        if data.loop is not None and data.loop.t_ns.size:
            n = data.loop.t_ns.size
            rec.log(data.loop.entity, rr.Points3D.from_fields(radii=rr.Radius.ui_points(2.0)),
                    static=True)
            rec.send_columns(data.loop.entity,
                             indexes=[rr.TimeColumn("t", duration=data.loop.t_ns.astype(
                                 "timedelta64[ns]"))],
                             columns=rr.Points3D.columns(positions=data.loop.xyz).partition(
                                 np.ones(n, dtype=np.int32)))
            rows[data.loop.entity] = n
        if data.event_t_ns.size:
            rec.send_columns("events", indexes=[rr.TimeColumn(
                "t", duration=data.event_t_ns.astype("timedelta64[ns]"))],
                columns=rr.TextLog.columns(text=list(data.event_text),
                                           level=list(data.event_level)))
            rows["events"] = int(data.event_t_ns.size)
    finally:
        rec.flush(timeout_sec=30.0)
        rec.disconnect()
    return ReplayStats(rows)
