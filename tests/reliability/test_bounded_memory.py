"""Long runs must not grow: the soak found `plant-sim serve` keeping every cycle's lateness
and work in Python lists for its final report (+1.7 MB/min at 500 Hz, ~4 GB in 8 h at
2 kHz). The statistics now live in fixed-size rings (exact maxima and counts, medians over
the most recent cycles)."""

from __future__ import annotations

import uuid

import can
import numpy as np

from plant_sim.node import Emulator
from plant_sim.server import STATS_WINDOW, StopFlag, _RecentNs, serve
from rtctl.config import load_config


def test_recent_ring_is_bounded_with_exact_max():
    r = _RecentNs(size=1024)
    rng = np.random.default_rng(3)
    values = rng.integers(0, 10_000, 10_000)
    values[17] = 99_999                                   # long gone from the ring
    for v in values:
        r.add(int(v))
    assert r.buf.size == 1024 and r.n == values.size
    assert r.max == 99_999
    assert r.median_us() == float(np.median(values[-1024:])) * 1e-3


def test_serve_report_from_the_rings():
    cfg = load_config(sets=["plant_sim.hysteresis_points=16", "plant_sim.elements=4",
                            "plant_sim.substeps=1"])
    bus = can.Bus(interface="virtual", channel=f"rel-mem-{uuid.uuid4().hex}",
                  receive_own_messages=False)
    t = [0]

    def clock() -> int:                                   # 100 µs a read: some cycles late
        t[0] += 100_000
        return t[0]

    try:
        rep = serve(Emulator(cfg, bus, t0_ns=0), busy_wait_us=0, stop=StopFlag(),
                    duration_s=1500 / cfg.loop.rate_hz, clock=clock)
    finally:
        bus.shutdown()
    assert rep.cycles + rep.missed == 1500 and rep.cycles < STATS_WINDOW
    assert 0 < rep.lateness_median_us <= rep.lateness_max_us
    assert 0 < rep.work_median_us <= rep.work_max_us
    assert rep.late_over_100us <= rep.cycles
