"""Sample ages and the free-running clock-offset filter (rtctl.runtime.timing) against
synthetic stamps with a known offset, transport jitter and stamp wrap-around."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.runtime.timing import WINDOW, OffsetFilter, SyncAges, sync_latencies


def _stream(offset_ns: int, n: int, seed: int, floor_ns: int, jitter_ns: float,
            period_ns: int = 500_000, wrap_us: int = 1 << 16):
    """(t_read, stamp) pairs: sampled at k·period on the loop clock, stamped on a sensor clock
    offset_ns ahead (µs, modulo wrap_us), read after floor + an exponential transport."""
    rng = np.random.default_rng(seed)
    t_sample = np.arange(n, dtype=np.int64) * period_ns + 10 * period_ns
    transport = floor_ns + rng.exponential(jitter_ns, n).astype(np.int64)
    stamps = ((t_sample + offset_ns) // 1000) % wrap_us
    return t_sample + transport, stamps, transport


@pytest.mark.parametrize("offset_ns", [0, 12_345_678, -40_000_000_000, 3_000_000_123])
def test_offset_and_age_recovered_across_the_wrap(offset_ns):
    floor, conv = 135_000, 50_000
    t_read, stamps, transport = _stream(offset_ns, 4 * WINDOW, 7, floor, 20_000)
    f = OffsetFilter(1 << 16, floor, conv)
    ages = np.array([f.update(int(t), int(s)) for t, s in zip(t_read, stamps, strict=True)])
    wrap = (1 << 16) * 1000
    err = ((f.offset_ns - offset_ns) + wrap // 2) % wrap - wrap // 2     # sensor − loop
    # the lower envelope of 64 exponential draws (mean 20 µs) sits within a few µs of the
    # floor, and the stamp's 1 µs quantum adds at most 1 µs
    assert abs(err) <= 5_000
    late = slice(2 * WINDOW, None)
    assert np.all(np.abs(ages[late] - (transport[late] + conv)) <= 6_000)
    assert 1000 / np.sqrt(12) <= f.sigma_ns <= 10_000


def test_offset_follows_a_drifting_clock():
    # 100 ppm: the sensor clock gains 50 ns a period; the estimate keeps up within a few µs
    n, period = 20 * WINDOW, 500_000
    t_sample = np.arange(n, dtype=np.int64) * period
    drift = (t_sample * 1e-4).astype(np.int64)
    stamps = ((t_sample + drift) // 1000) % (1 << 16)
    f = OffsetFilter(1 << 16, 0, 0)
    for t, s in zip(t_sample + 1000, stamps, strict=True):
        f.update(int(t), int(s))
    assert abs(f.offset_ns - int(drift[-1])) <= 5_000


def test_sync_ages_are_fixed_and_unknown_tags_nan():
    a = SyncAges(sync_wire_ns=95_000, conversion_ns=20_000)
    for k in range(100):
        a.sent(k, k * 500_000)
    assert a.age_ns(100 * 500_000, 99) == 500_000 - 95_000 + 20_000
    assert np.isnan(a.age_ns(100 * 500_000, 10))        # overwritten: older than the history


def test_sync_latencies_for_the_design():
    design = ["design.delay_s=0.0005", "design.sensor_delay_s=0.0005"]
    cfg = load_config(None, ["can.sync=true", "can.sensor_conversion_s=0.0001", *design])
    command_s, sensor_s = sync_latencies(cfg)
    assert command_s == pytest.approx(0.0005) and sensor_s == pytest.approx(0.0006)
    real = load_config(None, ["can.sync=true", "can.interface=socketcan", "can.channel=vcan0",
                              *design])
    assert sync_latencies(real)[1] == pytest.approx(0.0005 - 95e-6)   # the 4-byte SYNC


class _ArrayOffsetFilter:
    """The filter as first written (numpy window, modular arithmetic throughout): the
    reference the O(1) loop-path version must match sample for sample."""

    def __init__(self, wrap_us, floor_ns, conversion_ns):
        self.wrap_ns, self.floor_ns, self.conversion_ns = wrap_us * 1000, floor_ns, conversion_ns
        self._d = np.zeros(WINDOW, dtype=np.int64)
        self._n, self._lam, self._var = 0, 0, 0.0

    def _wrap(self, x):
        w = self.wrap_ns
        return (x + w // 2) % w - w // 2

    def update(self, t_read_ns, stamp_us):
        d = (t_read_ns - int(stamp_us) * 1000) % self.wrap_ns
        if self._n == 0:
            self._lam = d - self.floor_ns
        self._d[self._n % WINDOW] = d
        self._n += 1
        valid = self._d[:min(self._n, WINDOW)]
        rel = (valid - self._lam + self.wrap_ns // 2) % self.wrap_ns - self.wrap_ns // 2
        target = self._wrap(self._lam + int(rel.min()) - self.floor_ns)
        residual = self._wrap(target - self._lam)
        if self._n < WINDOW:
            self._lam = target
        else:
            self._lam = self._wrap(self._lam + int(round(residual / 16.0)))
        self._var += (residual * residual - self._var) / 16.0
        return self._wrap(d - self._lam) + self.conversion_ns


@pytest.mark.parametrize("seed, wrap_us", [(1, 1 << 16), (2, 1 << 16), (3, 1 << 32)])
def test_the_loop_path_filter_matches_the_array_reference(seed, wrap_us):
    """Offset steps (a sensor rebooting), drift, heavy-tailed transport and the stamp wrap."""
    rng = np.random.default_rng(seed)
    n, period = 12 * WINDOW, 500_000
    t_sample = np.arange(n, dtype=np.int64) * period + int(rng.integers(0, 10**12))
    offset = np.where(np.arange(n) < n // 2, 7_000_000_123, -2_500_000_000)
    offset = offset + (t_sample * 3e-5).astype(np.int64)
    transport = 90_000 + (rng.pareto(1.5, n) * 15_000).astype(np.int64)
    stamps = ((t_sample + offset) // 1000) % wrap_us
    fast, ref = OffsetFilter(wrap_us, 90_000, 30_000), _ArrayOffsetFilter(wrap_us, 90_000,
                                                                          30_000)
    for t, s in zip((t_sample + transport).tolist(), stamps.tolist(), strict=True):
        assert fast.update(t, s) == ref.update(t, s)
        assert fast.offset_ns == ref._wrap(-ref._lam)
        assert fast.sigma_ns == pytest.approx(np.sqrt(1000**2 / 12 + ref._var), rel=1e-12)
