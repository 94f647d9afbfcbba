"""The part's surface error (`rtctl.analysis.metrics`): judged at the true spindle angle, less
the runout; one entry per revolution; the spindle's rpm; the old figure under an ideal
spindle. Synthetic truth records, every expected value from its closed form."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.analysis.metrics import spindle_rpm, truth_metrics
from rtctl.config import load_config
from rtctl.design.reference import periodic_window_s, reference_at_angle_m, reference_m
from rtctl.recording.truth_format import TRUTH_DTYPE

H_NS = 62_500                     # 2 kHz, 8 substeps


def records(cfg, n, theta_of_t, speed_of_t, edge_of, runout_m=0.0, t_first_ns=0):
    """Truth rows at n substep nodes: θ(t) from the start, ω(t), edge = edge_of(t_s, θ)."""
    rec = np.zeros(n, dtype=TRUTH_DTYPE)
    t_ns = t_first_ns + np.arange(n, dtype=np.int64) * H_NS
    t = t_ns * 1e-9
    theta = theta_of_t(t)
    rec["t_ns"] = t_ns
    rec["cycle"] = np.arange(n) // 8
    rec["substep"] = np.arange(n) % 8
    rec["spindle_revolution"] = np.floor(theta / (2 * np.pi)).astype(np.int64)
    rec["spindle_angle_rad"] = theta - 2 * np.pi * rec["spindle_revolution"]
    rec["spindle_speed_rad_per_s"] = speed_of_t(t)
    rec["runout_m"] = runout_m * np.cos(theta)
    rec["cutting_edge_m"] = edge_of(t, theta) + rec["runout_m"]
    rec["tip_m"] = rec["cutting_edge_m"]
    return rec


def time_at(theta, target, t_from_s) -> float:
    """When the increasing θ(t) reaches `target` after t_from_s (bisection)."""
    lo, hi = t_from_s, t_from_s + 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if theta(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def angle_ramp_out_s(theta, t_start_s, origin, cfg) -> float:
    """The angle-synchronous ramp-out's start (s of part time, from t_start_s): where θ −
    origin reaches revolution K = ⌈(duration_s − ramp_s)·rpm/60⌉ (the first index at or after
    duration_s − ramp_s at the nominal speed, as the loop plays it)."""
    ref = cfg.reference
    t_star = ref.duration_s - ref.ramp_s
    # "at or after": an index within rounding of t_star counts
    phi_o = 2 * np.pi * np.ceil(t_star * ref.rpm / 60.0 - 1e-9)
    return time_at(theta, origin + phi_o, t_start_s) - t_start_s


def cfg_of(*sets):
    return load_config(None, ["reference.duration_s=0.2", "reference.ramp_s=0.02", *sets])


@pytest.mark.parametrize("rpm, lobes", [(3000.0, 2), (2400.0, 3)])
def test_ideal_spindle_gives_the_time_indexed_figure(rpm, lobes):
    """θ = ω0 t: the error and every revolution's RMS equal those against r(t − t_start).

    sync = "time" pinned: the time-indexed figure is time sync's (under the default angle
    sync the part starts at the first index after t_start, tested below)."""
    cfg = cfg_of("reference.sync=time", f"reference.rpm={rpm}", f"reference.lobes={lobes}",
                 "reference.harmonics=[[2, 0.1, 0.3]]")
    w0 = 2 * np.pi * rpm / 60
    t_start = 7 * 500_000                                       # a control instant
    n = int(0.2e9 / H_NS) + 8 * 7 + 1
    wobble = lambda t: 1e-7 * np.sin(2 * np.pi * 330 * t)   # noqa: E731 - some error to see
    rec = records(cfg, n, lambda t: w0 * t, lambda t: np.full(t.size, w0),
                  lambda t, th: reference_m(cfg.reference, t - t_start * 1e-9) + wobble(t))
    window = (t_start, int(rec["t_ns"][-1]))
    out = truth_metrics(rec, window, cfg)
    sel = rec[rec["t_ns"] >= t_start]
    e = sel["cutting_edge_m"] - sel["runout_m"] - reference_m(cfg.reference,
                                                              (sel["t_ns"] - t_start) * 1e-9)
    assert out["truth_rms_error_m"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-9)
    lo, hi = periodic_window_s(cfg.reference)
    n_revs = int(np.floor((hi - lo) / (60 / rpm) + 1e-9))
    assert len(out["revolution_rms_error_m"]) == n_revs
    tt = (sel["t_ns"] - t_start) * 1e-9
    for k, got in enumerate(out["revolution_rms_error_m"]):
        m = (tt >= lo + k * 60 / rpm - 1e-12) & (tt < lo + (k + 1) * 60 / rpm - 1e-12)
        assert got == pytest.approx(np.sqrt(np.mean(e[m] ** 2)), rel=1e-9)


@pytest.mark.parametrize("sync", ["time", "angle"])
def test_a_part_cut_at_the_true_angle_has_no_error(sync):
    """Speed 1.3 % off and ramping, 1 µm runout: an edge that follows r(θ) at the TRUE angle
    (plus the runout) is a perfect part; the same edge judged against time is far off."""
    cfg = cfg_of(f"reference.sync={sync}")
    w0, e, k = 2 * np.pi * 50.0, 0.013, 0.05
    theta = lambda t: w0 * (t + e * t + 0.5 * k * t**2) + 0.4       # noqa: E731
    speed = lambda t: w0 * (1 + e + k * t)                           # noqa: E731
    t_start = 3 * 500_000
    th_start = theta(t_start * 1e-9)
    t_part0 = t_start * 1e-9
    origin = th_start
    out_s = None
    if sync == "angle":   # the part from the first index at or after the start (bisection)
        origin = 2 * np.pi * np.ceil(th_start / (2 * np.pi))
        t_part0 = time_at(theta, origin, t_start * 1e-9)
        out_s = angle_ramp_out_s(theta, t_part0, origin, cfg)
    rec = records(cfg, 3300, theta, speed,
                  lambda t, th: reference_at_angle_m(cfg.reference, th - origin, t - t_part0,
                                                     ramp_out_start_s=out_s), runout_m=1e-6)
    out = truth_metrics(rec, (t_start, int(rec["t_ns"][-1])), cfg)
    # the metric finds the ramp-out's index crossing by linear interpolation of θ between
    # nodes h apart: time off by θ'' h²/8 / ω at most, the envelope's slope π/2 · stroke /
    # ramp_s times that (angle sync; time sync: rounding only)
    slope = np.pi / 2 * cfg.reference.stroke_m / cfg.reference.ramp_s
    bound = slope * w0 * k * (H_NS * 1e-9) ** 2 / 8 / w0 + 1e-15
    assert out["truth_rms_error_m"] < bound and out["truth_max_error_m"] < bound
    assert out["revolution_rms_error_m"] and max(out["revolution_rms_error_m"]) < 1e-15
    # an old log (no angle) of the same motion is judged by time: microns off
    old = rec.copy()
    old["spindle_angle_rad"] = np.nan
    assert truth_metrics(old, (t_start, int(rec["t_ns"][-1])), cfg)["truth_rms_error_m"] > 1e-6


def test_revolutions_are_index_to_index_with_angle_sync():
    """A constant error per revolution number: each entry is that revolution's value, for the
    revolutions from index to index (the part starts at the first index after the start)
    inside the periodic window of part time."""
    cfg = cfg_of("reference.sync=angle")
    w0 = 2 * np.pi * 50.0 * 1.02
    theta = lambda t: w0 * t + 1.0                                  # noqa: E731
    origin = 2 * np.pi                                              # the first index after 0
    t_part0 = (origin - 1.0) / w0
    out_s = angle_ramp_out_s(theta, t_part0, origin, cfg)
    errors = 1e-7 * (1 + np.arange(40))
    rec = records(cfg, 3300, theta, lambda t: np.full(t.size, w0),
                  lambda t, th: reference_at_angle_m(cfg.reference, th - origin, t - t_part0,
                                                     ramp_out_start_s=out_s)
                  + errors[np.floor(th / (2 * np.pi)).astype(int)])
    out = truth_metrics(rec, (0, int(rec["t_ns"][-1])), cfg)
    lo, hi = periodic_window_s(cfg.reference)
    end = min(hi, rec["t_ns"][-1] * 1e-9 - t_part0)
    want = [errors[n + 1] for n in range(40)                  # part revolution n = absolute n + 1
            if 2 * np.pi * n / w0 >= lo and 2 * np.pi * (n + 1) / w0 <= end]
    assert len(want) >= 5
    assert out["revolution_rms_error_m"] == pytest.approx(want, rel=1e-9)


def test_spindle_rpm_of_a_ramp():
    cfg = cfg_of()
    w0, k = 2 * np.pi * 50.0, 0.02
    rec = records(cfg, 3201, lambda t: w0 * (t + 0.5 * k * t**2), lambda t: w0 * (1 + k * t),
                  lambda t, th: np.zeros(t.size))
    got = spindle_rpm(rec)
    t_end = 3200 * H_NS * 1e-9
    assert got["min"] == pytest.approx(3000.0, rel=1e-12)
    assert got["max"] == pytest.approx(3000.0 * (1 + k * t_end), rel=1e-12)
    assert got["mean"] == pytest.approx(3000.0 * (1 + 0.5 * k * t_end), rel=1e-12)
    old = rec.copy()
    old["spindle_angle_rad"] = np.nan
    assert spindle_rpm(old) is None


def test_revolution_angle_map_rows_and_bins(tmp_path):
    """A constant error per revolution fills its row; the bins are the part's angle; the
    session figure draws the two angle panels from it."""
    from rtctl.analysis.figure import session_figure
    from rtctl.analysis.metrics import ANGLE_BINS, revolution_angle_map

    cfg = cfg_of("reference.sync=angle")
    w0 = 2 * np.pi * 50.0 * 0.99
    errors = 1e-7 * (1 + np.arange(40))
    theta = lambda t: w0 * t                                     # noqa: E731
    out_s = angle_ramp_out_s(theta, 0.0, 0.0, cfg)
    rec = records(cfg, 3300, theta, lambda t: np.full(t.size, w0),
                  lambda t, th: reference_at_angle_m(cfg.reference, th, t,
                                                     ramp_out_start_s=out_s)
                  + errors[np.floor(th / (2 * np.pi)).astype(int)]
                  + 1e-8 * np.cos(th))
    revs, centres, grid = revolution_angle_map(rec, (0, int(rec["t_ns"][-1])), cfg)
    assert grid.shape == (revs.size, ANGLE_BINS) and revs[0] == 0
    assert centres == pytest.approx((np.arange(ANGLE_BINS) + 0.5) * 2 * np.pi / ANGLE_BINS)
    for i, n in enumerate(revs[:-1]):                      # complete rows: every bin sampled
        assert np.all(np.isfinite(grid[i]))
        # bin mean of errors[n] + 1e-8 cos θ: within the cosine's spread over a 5° bin
        want = errors[n] + 1e-8 * np.cos(centres)
        assert np.max(np.abs(grid[i] - want)) < 1e-8 * (2 * np.pi / ANGLE_BINS)
    png = session_figure(tmp_path / "f.png", rec, np.zeros(0), (0, int(rec["t_ns"][-1])), cfg,
                         "t")
    assert png.stat().st_size > 10_000


def test_angle_sync_judges_from_the_index_that_starts_the_part():
    """Under angle sync the tool waits at rest for the first index after the schedule's
    start: what the truth shows before it (here 1 µm off) is not the part's surface."""
    cfg = cfg_of("reference.sync=angle")
    w0 = 2 * np.pi * 50.0
    theta = lambda t: w0 * t + 1.0                                  # noqa: E731
    origin, t_part0 = 2 * np.pi, (2 * np.pi - 1.0) / w0
    out_s = angle_ramp_out_s(theta, t_part0, origin, cfg)
    rec = records(cfg, 3300, theta, lambda t: np.full(t.size, w0),
                  lambda t, th: reference_at_angle_m(cfg.reference, th - origin, t - t_part0,
                                                     ramp_out_start_s=out_s)
                  + np.where(t < t_part0, 1e-6, 0.0))
    out = truth_metrics(rec, (0, int(rec["t_ns"][-1])), cfg)
    assert out["truth_max_error_m"] < 1e-15
