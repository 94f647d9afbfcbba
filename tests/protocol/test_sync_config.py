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


def test_sync_mode_gives_the_design_its_latencies_and_refuses_contradicting_ones(tmp_path):
    """can.sync = true alone: the design's command delay is one period and the sample's age one
    period less the Sync frame's wire time plus the conversion time (docs/protocol.md, Sync
    mode), set by the loader; a value given is kept, and refused when it contradicts them."""
    cfg = load_config(None, ["can.sync=true"])              # 2 kHz on the virtual bus: no wire
    assert (cfg.design.delay_s, cfg.design.sensor_delay_s) == pytest.approx((5e-4, 5e-4))
    cfg = load_config(None, ["can.sync=true", "loop.rate_hz=5000", "can.fd=true",
                             "can.sensor_conversion_s=2e-5"])
    assert (cfg.design.delay_s, cfg.design.sensor_delay_s) == pytest.approx((2e-4, 2.2e-4))
    cfg = load_config(None, ["can.sync=true", 'can.interface="socketcan"', 'reference.sync="time"'])
    wire_s = frame_time_s(4, False, 1e6, 1e6)               # the Sync frame on a real wire
    assert cfg.design.sensor_delay_s == pytest.approx(5e-4 - wire_s)
    assert 60e-6 < wire_s < 130e-6                          # 4 bytes at 1 Mbit/s, stuffed
    cfg = load_config(None, ["can.sync=true", "design.sensor_delay_s=6e-4"])   # given: kept
    assert (cfg.design.delay_s, cfg.design.sensor_delay_s) == pytest.approx((5e-4, 6e-4))
    with pytest.raises(ConfigError, match="design.delay_s = 0.0: can.sync = true fixes it"):
        load_config(None, ["can.sync=true", "design.delay_s=0.0"])
    with pytest.raises(ConfigError, match="design.sensor_delay_s = 0.002"):
        load_config(None, ["can.sync=true", "design.sensor_delay_s=0.002"])
    # a file that gives a contradicting value is refused as the overrides are; one that
    # turns sync on alone is completed; free-running keeps the design's zero latencies
    bad = tmp_path / "bad.toml"
    bad.write_text("[can]\nsync = true\n[design]\ndelay_s = 0.0\n")
    with pytest.raises(ConfigError, match="design.delay_s = 0.0"):
        load_config(bad)
    good = tmp_path / "good.toml"
    good.write_text("[can]\nsync = true\n")
    assert load_config(good).design.delay_s == pytest.approx(5e-4)
    assert load_config(None).design.delay_s == 0.0
