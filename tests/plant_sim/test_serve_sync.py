"""`plant-sim serve` in sync mode: woken by SYNC (not its own clock), flywheeling through a
missing SYNC and catching up a counter jump; deterministic with an injected clock."""

from __future__ import annotations

import itertools

from plant_sim.server import StopFlag, serve
from rtctl.protocol import AmplifierMode, build_current_command, build_sync, to_can_message
from tests.plant_sim.conftest import tip_positions

FAST = ("plant_sim.truth=design-model", "plant_sim.hysteresis_points=32", "can.sync=true",
        "design.delay_s=0.0005", "design.sensor_delay_s=0.0005")


def test_serve_sync_is_woken_by_sync_and_flywheels(rig_factory):
    rig = rig_factory(*FAST)
    period = rig.period_ns
    for i, k in enumerate((0, 1, 2, 5)):          # SYNC 3 and 4 never come: a stall
        rig.ctl_bus.send(to_can_message(build_sync(rig.protocol, k, counter=i & 0xF)))
        rig.ctl_bus.send(to_can_message(build_current_command(
            rig.protocol, 0.1 * (k + 1), enable=True, mode=AmplifierMode.CURRENT,
            counter=(i + 1) & 0xF)))
    ticks = itertools.count()
    clock = lambda: next(ticks) * period // 4     # noqa: E731 -- a quarter period per read
    # the frames were queued before the node started: their stamps (the virtual bus's send
    # time) are judged on a wall clock before them, so none is taken for a backlog
    rep = serve(rig.emu, busy_wait_us=0.0, stop=StopFlag(), duration_s=8 * period * 1e-9,
                clock=clock, wall=lambda: 0)
    tags = [f.sample_tag for f in tip_positions(rig.receive())]
    assert tags == [0, 1, 2, 5]                   # one sample per SYNC, none without
    assert rep.syncs == 4 and rep.cycles == 4
    # SYNC 5 after SYNC 2: periods 3 and 4 advanced first; 6 and 7 flywheel on the clock
    assert rep.flywheel_periods == 4 and rep.sync_late == 0
    assert rep.samples_superseded == 0 and rep.sync_backlog_max_us == 0.0
    assert rig.emu.state.t_ns == 8 * period
    assert rig.emu.stats.commands == 4 and rig.emu.decoder.counts.sum() == 0


def test_a_sync_that_comes_after_its_period_flywheeled_does_not_advance_it_again(rig_factory):
    """SYNC 2 arrives after the node gave up waiting and flywheeled its period: its command
    is latched but no sample goes out under its tag (the plant is already a period past it),
    and the plant stays on the controller's timeline (SYNC 3's period is the 4th, not the
    5th)."""
    from plant_sim.server import serve_sync

    rig = rig_factory(*FAST)
    period = rig.period_ns
    p = rig.protocol

    def cmd(i):
        return to_can_message(build_current_command(p, 0.1, enable=True,
                                                    mode=AmplifierMode.CURRENT, counter=i))
    frames = [to_can_message(build_sync(p, 0, counter=0)), cmd(1),
              to_can_message(build_sync(p, 1, counter=1)), cmd(2), None,
              to_can_message(build_sync(p, 2, counter=2)), cmd(3),
              to_can_message(build_sync(p, 3, counter=3)), cmd(4)]
    now = {"t": 0}
    stop = StopFlag()

    def clock():
        now["t"] += period // 8
        return now["t"]

    def recv(timeout):
        if not frames:
            stop.stop = True
            return None
        f = frames.pop(0)
        if f is None:                       # nothing came for the whole wait
            now["t"] += int(timeout * 1e9) + 1
        return f

    rig.emu.bus.recv = recv
    rep = serve_sync(rig.emu, stop=stop, clock=clock)
    assert rep.flywheel_periods == 1 and rep.sync_late == 1
    assert rig.emu.state.t_ns == 4 * period          # 0, 1, flywheel (2), 3
    tags = [f.sample_tag for f in tip_positions(rig.receive())]
    assert tags == [0, 1, 3]


def test_the_backlog_is_each_sync_s_handling_less_its_receive_stamp(rig_factory):
    """Three SYNCs stamped on arrival at 1.0 s, handled 50 µs, 1.2 ms and 3 ms later (a node
    that fell behind): the report's backlog shows it; a frame without a stamp is left out.
    The two a period or more late advance the plant but send no sample (it would be read a
    period late, stale)."""
    rig = rig_factory(*FAST)
    p = rig.protocol
    waits_ns = [50_000, 1_200_000, 3_000_000, None]
    frames = []
    for k, w in enumerate(waits_ns):
        msg = to_can_message(build_sync(p, k, counter=k))
        msg.timestamp = 0.0 if w is None else 1.0
        frames.append(msg)
    handled = iter(1_000_000_000 + w for w in waits_ns if w is not None)
    rep = _serve_frames(rig, frames, wall=lambda: next(handled))
    assert rep.syncs == 4 and rep.cycles == 4 and rig.emu.state.t_ns == 4 * rig.period_ns
    assert rep.sync_backlog_max_us == 3000.0 and rep.sync_backlog_median_us == 1200.0
    assert rep.sync_backlog_over_1ms == 2 and rep.samples_superseded == 2
    assert [f.sample_tag for f in tip_positions(rig.receive())] == [0, 3]


def test_a_sync_just_under_a_period_late_still_samples(rig_factory):
    rig = rig_factory(*FAST)
    msg = to_can_message(build_sync(rig.protocol, 0, counter=0))
    msg.timestamp = 2.0
    rep = _serve_frames(rig, [msg], wall=lambda: 2_000_000_000 + rig.period_ns - 1)
    assert rep.samples_superseded == 0
    assert [f.sample_tag for f in tip_positions(rig.receive())] == [0]


def _serve_frames(rig, frames: list, wall):
    """serve_sync over `frames` (then silence: it stops), a microsecond a clock read, the
    handling instants from `wall`."""
    from plant_sim.server import serve_sync

    stop, ticks = StopFlag(), itertools.count()

    def recv(timeout):
        if not frames:
            stop.stop = True
            return None
        return frames.pop(0)

    rig.emu.bus.recv = recv
    return serve_sync(rig.emu, stop=stop, clock=lambda: next(ticks) * 1000, wall=wall)
