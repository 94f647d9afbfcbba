"""Sync mode: a sample taken on this cycle's own SYNC waits for the next cycle, so every
sample is used exactly one period old whatever the bus's speed."""

from __future__ import annotations

import can
import pytest

from rtctl.config import load_config
from rtctl.protocol import build_tip_position, to_can_message
from rtctl.runtime.busio import BusIO

SYNC = ["can.sync=true", "design.delay_s=5e-4", "design.sensor_delay_s=5e-4"]


@pytest.fixture
def buses():
    a = can.Bus(interface="virtual", channel="early-sample", receive_own_messages=False)
    b = can.Bus(interface="virtual", channel="early-sample", receive_own_messages=False)
    yield a, b
    a.shutdown()
    b.shutdown()


def test_an_early_sample_is_the_next_cycles(buses):
    ctl, sensor = buses
    cfg = load_config(sets=SYNC)
    io = BusIO(ctl, cfg.can)
    period = 500_000
    io.send_sync(4, 4 * period)
    sensor.send(to_can_message(build_tip_position(io.protocol, 1234, valid=True, counter=0,
                                                  sample_tag=4)))
    inp = io.read(4 * period, [])
    assert not inp.position_fresh                     # taken on this cycle's SYNC: kept
    io.send_sync(5, 5 * period)
    inp = io.read(5 * period, [])
    assert inp.position_fresh and inp.position_m == pytest.approx(1234e-9)
    assert inp.sample_age_ns == pytest.approx(period)   # one period old, as designed
    # a sample of the previous SYNC that arrives late is used at once
    sensor.send(to_can_message(build_tip_position(io.protocol, 999, valid=True, counter=1,
                                                  sample_tag=5)))
    io.send_sync(6, 6 * period)
    inp = io.read(6 * period, [])
    assert inp.position_fresh and inp.position_m == pytest.approx(999e-9)
    assert inp.sample_age_ns == pytest.approx(period)


def test_free_running_samples_are_never_held(buses):
    ctl, sensor = buses
    io = BusIO(ctl, load_config().can)
    sensor.send(to_can_message(build_tip_position(io.protocol, 42, valid=True, counter=0,
                                                  sample_tag=0)))
    assert io.read(0, []).position_fresh
