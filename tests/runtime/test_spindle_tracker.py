"""The loop's view of the spindle: unwrapped angle, speed and extrapolation from encoder
samples, against the closed form of a spindle turning at a known (changing) speed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.runtime.spindle import SpindleTracker, first_index_at_or_after

TWO_PI = 2.0 * math.pi


def _encoder(theta: np.ndarray, counts: int, wrap: int):
    """What the sensor sends: count = floor(N θ/2π) mod N, revolution mod wrap."""
    rev = np.floor(theta / TWO_PI).astype(np.int64)
    count = np.floor((theta / TWO_PI - rev) * counts).astype(np.int64)
    return count, rev % wrap


@pytest.mark.parametrize("rpm, counts, wrap", [(3000.0, 65536, 16), (600.0, 4096, 16),
                                               (6000.0, 1 << 20, 256), (2950.0, 65536, 256)])
def test_angle_and_speed_follow_a_turning_spindle(rpm, counts, wrap):
    period_ns = 500_000
    t = np.arange(400) * period_ns + 123_456
    w = TWO_PI * rpm / 60.0 * 1.007
    theta = 5.9 + w * t * 1e-9
    count, rev = _encoder(theta, counts, wrap)
    tr = SpindleTracker(counts, wrap)
    got = np.array([tr.sample(int(c), int(r), int(ti)) for c, r, ti in zip(count, rev, t,
                                                                         strict=True)])
    quantum = TWO_PI / counts
    # unwrapped across every revolution wrap, within one count of the truth (less the start)
    err = (got - got[0]) - (theta - theta[0])
    assert np.all(np.abs(err) <= 1.01 * quantum)
    assert tr.omega == pytest.approx(w, rel=20 * quantum / (w * 15 * period_ns * 1e-9) + 1e-9)
    # extrapolated a period and a half on: within the quantum and the speed's error
    t_next = int(t[-1]) + 3 * period_ns // 2
    want = (theta[-1] - theta[0]) + w * 1.5 * period_ns * 1e-9
    assert tr.angle_at(t_next) - got[0] == pytest.approx(want, abs=3 * quantum)


def test_a_speed_ramp_is_followed_within_the_window():
    """2 %/s: the window's slope lags the speed by half its span at most."""
    counts, period_ns = 65536, 500_000
    t = np.arange(2000) * period_ns
    w0, k = TWO_PI * 50.0, 0.02 * TWO_PI * 50.0
    ts = t * 1e-9
    theta = w0 * ts + 0.5 * k * ts * ts
    count, rev = _encoder(theta, counts, 16)
    tr = SpindleTracker(counts, 16)
    for c, r, ti in zip(count, rev, t, strict=True):
        tr.sample(int(c), int(r), int(ti))
    mid = ts[-1] - 7.5 * period_ns * 1e-9        # the window's centre
    assert tr.omega == pytest.approx(w0 + k * mid, rel=1e-4)


def test_the_first_index_at_or_after():
    assert first_index_at_or_after(3 * TWO_PI) == pytest.approx(3 * TWO_PI)
    assert first_index_at_or_after(3 * TWO_PI + 1e-3) == pytest.approx(4 * TWO_PI)
    assert first_index_at_or_after(0.0) == 0.0
    assert first_index_at_or_after(-0.5) == 0.0


def test_nothing_known_before_two_samples():
    tr = SpindleTracker(65536, 16)
    assert not tr.known
    tr.sample(100, 0, 0)
    assert not tr.known
    tr.sample(1800, 0, 500_000)
    assert tr.known and tr.omega > 0


@pytest.mark.parametrize("rpm", [600.0, 3000.0, 6000.0])
def test_offset_re_estimates_move_the_extrapolation_not_the_speed(rpm):
    """Samples on the sensor's timeline (their stamps) with a map to the loop clock that steps
    by up to ±150 µs, as a free-running offset filter's re-estimates do: the speed stays that
    of the encoder counts over the stamps (within the encoder's quantum), and the angle at a
    loop instant t is extrapolated from the newest sample's loop instant (stamp + its map)."""
    counts, wrap, period_ns = 65536, 16, 500_000
    omega = TWO_PI * rpm / 60.0
    rng = np.random.default_rng(5)
    stamps = np.arange(64) * period_ns + 7_000_000
    theta = omega * stamps * 1e-9
    count, rev = _encoder(theta, counts, wrap)
    maps = np.cumsum(rng.choice([0, 0, 0, 150_000, -150_000], size=stamps.size))
    tr = SpindleTracker(counts, wrap)
    for c, n, s, m in zip(count.tolist(), rev.tolist(), stamps.tolist(), maps.tolist(),
                          strict=True):
        tr.sample(c, n, s, m)
        if tr.known:
            span_s = (len(tr._win) - 1) * period_ns * 1e-9
            assert abs(tr.omega - omega) <= 2 * TWO_PI / counts / span_s + 1e-9 * omega
    t_loop = int(stamps[-1] + maps[-1] + 300_000)
    expect = TWO_PI * (np.floor(theta[-1] / TWO_PI) + count[-1] / counts) + omega * 300e-6
    assert tr.angle_at(t_loop) == pytest.approx(expect, abs=4 * TWO_PI / counts)
