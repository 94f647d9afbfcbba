"""Load-time checks of the sync and look-ahead keys against the protocol: the SYNC frame counts
in the bus load, and a classic CurrentCommand carries one look-ahead setpoint."""

from __future__ import annotations

import pytest

from rtctl.config import ConfigError, load_config
from rtctl.protocol.busload import LoadCase, bus_load, frame_time_s

SYNC = ("can.sync=true", "design.delay_s=0.0005", "design.sensor_delay_s=0.0005")


def test_sync_frame_counts_in_the_bus_load():
    free = LoadCase("x", 2000.0, False, 8, 1e6, 1e6)
    sync = LoadCase("x", 2000.0, False, 8, 1e6, 1e6, sync=True)
    assert bus_load(sync) - bus_load(free) == pytest.approx(2000.0 * frame_time_s(4, False, 1e6,
                                                                                   1e6))
    # by time (pinned): the Sync frame alone on top of the two data frames; by angle the
    # classic SpindleAngle frame counts too (tests/config/test_spindle_keys.py)
    time = ['reference.sync="time"']
    load_config(None, [*SYNC, *time])                         # 2 kHz classic: ~76 %, fits
    with pytest.raises(ConfigError, match="and a Sync"):
        load_config(None, [*SYNC, *time, "loop.rate_hz=3000"])    # fits only without SYNC
    load_config(None, [*time, "loop.rate_hz=3000"])


def test_lookahead_limited_by_the_frame():
    load_config(None, ["actuator.lookahead_cycles=1"])
    load_config(None, ["actuator.lookahead_cycles=4", "can.fd=true"])
    with pytest.raises(ConfigError, match="at most 1 look-ahead"):
        load_config(None, ["actuator.lookahead_cycles=2"])


def test_sync_mode_refuses_a_design_without_its_latencies():
    with pytest.raises(ConfigError, match="design.delay_s = 0.0: can.sync = true fixes it"):
        load_config(None, ["can.sync=true"])
    with pytest.raises(ConfigError, match="design.sensor_delay_s"):
        load_config(None, ["can.sync=true", "design.delay_s=0.0005"])
    load_config(None, ["can.sync=true", "design.delay_s=0.0005", "design.sensor_delay_s=0.0005"])
