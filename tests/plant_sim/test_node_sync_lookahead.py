"""The emulator's sync mode (SYNC latches the command, samples, publishes) and its amplifier's
look-ahead (played through missing commands, reported in AmplifierStatus)."""

from __future__ import annotations

import pytest

from rtctl.protocol import (
    AmplifierMode,
    AmplifierStatusFrame,
    build_current_command,
    build_sync,
    to_can_message,
)
from tests.plant_sim.conftest import tip_positions

FAST = ("plant_sim.hysteresis_points=32", "plant_sim.status_rate_hz=2000",
        "plant_sim.amplifier_hold=zero")


def _command(rig, current_A: float, lookahead_A=()) -> None:
    rig._counter = (rig._counter + 1) & 0xF
    kw = {"command_time_us": rig.t_ns // 1000} if rig.cfg.can.fd else {}
    frame = build_current_command(rig.protocol, current_A, enable=True,
                                  mode=AmplifierMode.CURRENT, counter=rig._counter,
                                  lookahead_A=lookahead_A, **kw)
    rig.ctl_bus.send(to_can_message(frame))


def _sync(rig, k: int) -> None:
    rig.ctl_bus.send(to_can_message(build_sync(rig.protocol, k & 0xFFFF, counter=k & 0xF)))


def _free_cycle(rig, current_A=None, lookahead_A=()) -> list:
    rig.emu.publish(rig.t_ns)
    got = rig.receive()
    if current_A is not None:
        _command(rig, current_A, lookahead_A)
    rig.emu.consume(rig.t_ns)
    rig.emu.advance(rig.t_ns, rig.period_ns)
    rig.t_ns += rig.period_ns
    return got


@pytest.mark.parametrize("cycles", [4, 2, 0])
def test_lookahead_plays_through_missing_commands_then_holds(rig_factory, cycles):
    rig = rig_factory(*FAST, "can.fd=true", f"actuator.lookahead_cycles={cycles}")
    _free_cycle(rig, 1.0, (1.1, 1.2, 1.3, 1.4))
    assert rig.emu.state.ramp_end_A == pytest.approx(1.0, abs=1e-6)
    reached, reports = [], []
    for _ in range(6):                   # the controller is silent: a stall
        got = _free_cycle(rig)
        reports += [f for f in got if isinstance(f, AmplifierStatusFrame)]
        reached.append(rig.emu.state.ramp_end_A)
    played = [1.1, 1.2, 1.3, 1.4][:cycles]
    expected = played + [played[-1] if played else 1.0] * (6 - cycles)
    assert reached == pytest.approx(expected, abs=1e-4)        # 64 µA quantum
    assert rig.emu.stats.lookahead_periods == cycles
    # each report describes the period before it: active while the buffer played
    after = [f for f in _free_cycle(rig) if isinstance(f, AmplifierStatusFrame)]
    flags = [r.lookahead_active for r in reports[1:] + after]
    assert flags == [True] * cycles + [False] * (6 - cycles)
    assert (reports[1:] + after)[-1].lookahead_played == cycles
    _free_cycle(rig, 0.5)                # a new command ends the look-ahead
    assert rig.emu.state.ramp_end_A == pytest.approx(0.5, abs=1e-6)


def test_classic_frame_carries_one_lookahead(rig_factory):
    rig = rig_factory(*FAST, "actuator.lookahead_cycles=1")
    _free_cycle(rig, 1.0, (1.25,))
    _free_cycle(rig)
    _free_cycle(rig)
    assert rig.emu.state.ramp_end_A == pytest.approx(1.25, abs=1e-4)
    assert rig.emu.stats.lookahead_periods == 1 and rig.emu.stats.held_periods == 1


def test_sync_mode_samples_on_sync_and_applies_the_command_one_sync_later(rig_factory):
    rig = rig_factory(*FAST, "can.sync=true", "design.delay_s=0.0005",
                      "design.sensor_delay_s=0.0005")
    rig.emu.consume(rig.t_ns)                     # nothing on the bus: nothing published
    assert rig.receive() == []
    applied = []
    for k in range(4):
        _sync(rig, 100 + k)                       # the controller's cycle starts with SYNC
        _command(rig, 0.5 * (k + 1))              # ... and ends with its command
        rig.emu.consume(rig.t_ns)
        rig.emu.advance(rig.t_ns, rig.period_ns)
        rig.t_ns += rig.period_ns
        applied.append(rig.emu.state.ramp_end_A)
        (tip,) = tip_positions(rig.receive())
        assert tip.sample_tag == 100 + k          # the SYNC it was taken on
    # the command sent after SYNC k is latched at SYNC k+1 (its setpoint, the current at the
    # end of that period)
    assert applied == pytest.approx([0.0, 0.5, 1.0, 1.5], abs=1e-6)
    assert rig.emu.stats.syncs == 4 and rig.emu.stats.flywheel_periods == 0


def test_sync_mode_without_sync_flywheels_on_the_lookahead(rig_factory):
    rig = rig_factory(*FAST, "can.sync=true", "design.delay_s=0.0005",
                      "design.sensor_delay_s=0.0005", "can.fd=true", "actuator.lookahead_cycles=4")
    _sync(rig, 0)
    _command(rig, 1.0, (1.1, 1.2))
    rig.emu.consume(rig.t_ns)
    rig.emu.advance(rig.t_ns, rig.period_ns)
    rig.t_ns += rig.period_ns
    _sync(rig, 1)                                 # latches 1.0, then the controller stalls
    rig.emu.consume(rig.t_ns)
    rig.emu.advance(rig.t_ns, rig.period_ns)
    rig.t_ns += rig.period_ns
    rig.receive()
    reached = []
    for _ in range(3):                            # no SYNC, no command: flywheel periods
        rig.emu.consume(rig.t_ns)
        rig.emu.advance(rig.t_ns, rig.period_ns)
        rig.t_ns += rig.period_ns
        reached.append(rig.emu.state.ramp_end_A)
    assert reached == pytest.approx([1.1, 1.2, 1.2], abs=1e-4)
    assert rig.emu.stats.flywheel_periods == 3
    assert tip_positions(rig.receive()) == []     # the sensor samples only on SYNC


def test_sync_mode_status_keeps_its_rate_when_syncs_skip_periods(rig_factory):
    # SYNC only in odd periods (every other one flywheels): the status (100 Hz = every 20
    # periods at 2 kHz) still goes out on the first SYNC a status period after the last
    rig = rig_factory("plant_sim.hysteresis_points=32", "can.sync=true", "design.delay_s=0.0005",
                      "design.sensor_delay_s=0.0005")
    statuses = 0
    for k in range(100):
        if k % 2 == 1:
            _sync(rig, k)
        rig.emu.consume(rig.t_ns)
        rig.emu.advance(rig.t_ns, rig.period_ns)
        rig.t_ns += rig.period_ns
        statuses += sum(isinstance(f, AmplifierStatusFrame) for f in rig.receive())
    assert statuses == 5            # periods 1, 21, 41, 61, 81


def _latched_at_sync_1(rig_factory):
    """A sync-mode FD rig with 4 look-ahead setpoints: SYNC 0, the command 1.0 A (look-ahead
    1.1 … 1.4 A), period 0, then SYNC 1 on the bus; and `period()`, which consumes the bus,
    advances one period and gives the amplifier's setpoint at its end."""
    rig = rig_factory(*FAST, "can.sync=true", "design.delay_s=0.0005",
                      "design.sensor_delay_s=0.0005", "can.fd=true", "actuator.lookahead_cycles=4")

    def period() -> float:
        rig.emu.consume(rig.t_ns)
        rig.emu.advance(rig.t_ns, rig.period_ns)
        rig.t_ns += rig.period_ns
        return rig.emu.state.ramp_end_A

    _sync(rig, 0)
    _command(rig, 1.0, (1.1, 1.2, 1.3, 1.4))
    period()
    _sync(rig, 1)
    return rig, period


@pytest.mark.parametrize("lookahead, expected", [
    ((2.1, 2.2, 2.3, 2.4), [2.2, 2.3, 2.4, 2.4]),   # from its setpoint for the present period
    ((2.1,), [2.1, 2.1, 2.1, 2.1]),                 # all of them past: the newest one holds
])
def test_a_command_that_comes_after_its_period_plays_from_the_present_one(rig_factory, lookahead,
                                                                         expected):
    """The controller loses the CPU after SYNC 1 and before its command: the amplifier
    flywheels two periods on the previous frame's look-ahead, then the command arrives. It
    answers SYNC 1 (the last SYNC before it), so it was due in period 2: its own setpoint and
    its first look-ahead belong to periods already played, and period 4 plays its second.
    Played from its first it would put the plant two periods back on the part."""
    rig, period = _latched_at_sync_1(rig_factory)
    assert period() == pytest.approx(1.0, abs=1e-6)          # latched at SYNC 1
    flywheel = [period(), period()]                          # the controller is stalled
    assert flywheel == pytest.approx([1.1, 1.2], abs=1e-4)
    _command(rig, 2.0, lookahead)                            # ... and sends its command late
    reached = [period() for _ in range(4)]
    assert reached == pytest.approx(expected, abs=1e-4)      # 64 µA quantum
    assert rig.emu.stats.late_commands == 1
    _sync(rig, 2)                  # the controller is back, on time (the next rolling counter)
    _command(rig, 0.5)
    period()
    _sync(rig, 3)
    assert period() == pytest.approx(0.5, abs=1e-6) and rig.emu.stats.late_commands == 1


def test_a_sync_that_came_after_its_period_still_places_the_command_that_answers_it(
        rig_factory):
    """SYNC 2 arrives after period 2 was flywheeled (the server latches it and calls
    `unsync(1)`); the command that answers it was due in period 3, comes after that period
    flywheeled too, and period 4 plays its first look-ahead."""
    rig, period = _latched_at_sync_1(rig_factory)
    assert period() == pytest.approx(1.0, abs=1e-6)
    assert period() == pytest.approx(1.1, abs=1e-4)          # period 2: a flywheel
    _sync(rig, 2)                                            # ... then its SYNC
    rig.emu.consume(rig.t_ns)
    assert rig.emu.synced
    rig.emu.unsync(1)
    assert period() == pytest.approx(1.2, abs=1e-4)          # period 3: a flywheel
    _command(rig, 2.0, (2.1, 2.2))
    assert [period(), period()] == pytest.approx([2.1, 2.2], abs=1e-4)
    assert rig.emu.stats.late_commands == 1
