"""The emulated amplifier plays a CAN FD command's full look-ahead (24 setpoints, 12 ms at
2 kHz) through a controller stall, then holds; its watchdog still counts from the last command
that arrived."""

from __future__ import annotations

import pytest

from rtctl.protocol import AmplifierStatusFrame
from tests.plant_sim.test_node_sync_lookahead import FAST, _free_cycle


def _ramp(i: int) -> float:
    """Setpoint i periods after the command: steps of 0.05 A, alternating in size."""
    return 1.0 + 0.05 * i + (0.01 if i % 2 else 0.0)


@pytest.mark.parametrize("cycles", [24, 17])
def test_24_setpoints_play_through_a_stall_then_hold(rig_factory, cycles):
    rig = rig_factory(*FAST, "can.fd=true", f"actuator.lookahead_cycles={cycles}",
                      "plant_sim.watchdog_s=0.02")
    la = tuple(_ramp(i) for i in range(1, 25))
    _free_cycle(rig, 1.0, la)
    assert rig.emu.state.ramp_end_A == pytest.approx(1.0, abs=1e-6)
    reached, reports = [], []
    for _ in range(28):                  # the controller is silent for 14 ms
        got = _free_cycle(rig)
        reports += [f for f in got if isinstance(f, AmplifierStatusFrame)]
        reached.append(rig.emu.state.ramp_end_A)
    played = list(la[:cycles])
    # each setpoint is within half a 64 µA unit of its own value: no drift over 24 steps
    assert reached == pytest.approx(played + [played[-1]] * (28 - cycles), abs=32e-6 + 1e-9)
    assert rig.emu.stats.lookahead_periods == cycles
    assert rig.emu.stats.held_periods == 28 - cycles
    after = [f for f in _free_cycle(rig) if isinstance(f, AmplifierStatusFrame)]
    flags = [r.lookahead_active for r in reports[1:] + after]
    assert flags == [True] * cycles + [False] * (28 - cycles)
    assert (reports[1:] + after)[-1].lookahead_played == cycles
    _free_cycle(rig, 0.5)                # a new command ends the look-ahead
    assert rig.emu.state.ramp_end_A == pytest.approx(0.5, abs=1e-6)


def test_the_watchdog_still_ends_a_long_look_ahead(rig_factory):
    """plant_sim.watchdog_s = 10 ms (the default) is 20 periods at 2 kHz: the amplifier
    disables in the stall's 21st period, whatever look-ahead remains (the configuration
    needs watchdog_s > lookahead_cycles periods for the whole buffer to play)."""
    rig = rig_factory(*FAST, "can.fd=true", "actuator.lookahead_cycles=24")
    assert rig.cfg.plant_sim.watchdog_s == pytest.approx(0.01)
    _free_cycle(rig, 1.0, tuple(_ramp(i) for i in range(1, 25)))
    reports = []
    for _ in range(24):
        reports += [f for f in _free_cycle(rig) if isinstance(f, AmplifierStatusFrame)]
    codes = [r.fault_code for r in reports]
    assert codes[:20] == [0] * 20 and 0x01 in codes[20:]      # FAULT_CODE_COMMAND_TIMEOUT
