"""Realtime mode: the emulator on a real bus at its own fixed rate (`plant-sim serve`).

The loop owns time (one clock read per period; docs/architecture.md): absolute deadlines
t_k = t0 + k·Δt on `time.monotonic_ns`, each reached by a sleep and a short busy-wait tail
(loop.busy_wait_us). Per cycle:

    at t_k:          publish(t_k)          TipPosition (+ AmplifierStatus at its rate)
    at t_k + Δt/2:   consume(t_k)          commands that arrived (the controller replies to
                                           the position within half a period)
                     advance(t_k, Δt)      physics over [t_k, t_{k+1}]; the period's truth
                                           is pushed into the truth writer's ring
                     [every ~0.1 s]        TruthWriter.check(): is the writer alive?

so a command sent in reply to the position of cycle k is ramped in over [t_k, t_{k+1}] exactly as
in lockstep. A cycle whose deadline has already passed by a whole period is not published
(never burst to catch up): the physics still advances over it (time passes for the real
plant), and it is counted in `missed`. SIGTERM/SIGINT stop the loop between cycles; the truth
MCAP is finished and the exit code is 0.

Sync mode (can.sync = true, `serve_sync`): the node is event-driven, woken by the controller's
SYNC instead of its own clock. It blocks on the bus; a SYNC k publishes the sample taken on it,
latches the command received after SYNC k−1 and advances the physics over [t_k, t_{k+1}] at
once (it needs nothing else). Without a SYNC for 2.5 periods (the controller lost the CPU) it
flywheels: the physics advances a period on its own clock and the amplifier plays its
look-ahead. A SYNC whose counter jumps over periods not yet flywheeled advances them first; one
that arrives after its period was already flywheeled is counted in `sync_late`: its command is
latched, no sample is taken (the plant is already past that SYNC's instant) and the physics
does not advance again (the plant stays on the controller's timeline). A node that lost the
CPU and handles a SYNC a period or more after its arrival (its receive stamp) has fallen
behind the controller, which has sent the next SYNC and read already: that SYNC's command is
latched and its period advanced, but no frames go out (`samples_superseded`): its sample
could only be read a period late and would not be fused, and the node catches up sooner
without sending it (measured here: a node 3-9 periods behind after a 2-3 ms stall stayed
behind for 12 ms, and the controller's sensor timed out on samples all stale).

The truth log's encoding and file I/O are not in this process: `plant_sim.truth_writer` runs
them in a child process fed through a shared-memory ring (the loop only copies each period
into a ring slot, ~2 µs). A writer that dies or fails is reported in `ServeReport` (and through
`warn` at once); the loop keeps serving the bus and the ring counts the periods it drops.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from plant_sim.node import Emulator
from plant_sim.truth_writer import TruthWriter
from rtctl.protocol import MessageKind

#: Cycles whose lateness and work the medians are taken over (the most recent ones); max
#: and the count of late cycles cover every cycle. Bounded: serve runs for hours.
STATS_WINDOW = 1 << 16
#: How often the loop asks the truth writer whether it is alive (a waitpid), ns.
TRUTH_CHECK_NS = 100_000_000


class _RecentNs:
    """Fixed-size ring of the most recent values (ns) plus the exact maximum."""

    def __init__(self, size: int = STATS_WINDOW) -> None:
        self.buf = np.zeros(size, dtype=np.int64)
        self.n = 0
        self.max = 0

    def add(self, value_ns: int) -> None:
        self.buf[self.n % self.buf.size] = value_ns
        self.n += 1
        if value_ns > self.max:
            self.max = value_ns

    def median_us(self) -> float:
        return float(np.median(self.buf[:min(self.n, self.buf.size)])) * 1e-3


@dataclass
class ServeReport:
    """What the realtime loop did (lateness of the publish instants, in µs; medians over the
    last STATS_WINDOW cycles, maxima and counts over all)."""
    cycles: int = 0
    missed: int = 0
    late_over_100us: int = 0
    lateness_median_us: float = 0.0
    lateness_max_us: float = 0.0
    work_median_us: float = 0.0       # publish + consume + advance (+ truth ring push) per cycle
    work_max_us: float = 0.0
    commands: int = 0
    rejected_frames: int = 0
    truth_periods_dropped: int = 0    # truth ring full: periods the writer never got
    truth_writer_error: str = ""      # first problem TruthWriter.check() reported
    syncs: int = 0                    # sync mode: SYNC frames that started a period
    flywheel_periods: int = 0         # sync mode: periods advanced without a SYNC
    sync_late: int = 0                # sync mode: SYNCs for a period already flywheeled
    # sync mode: how long after its arrival (the bus's receive stamp) each SYNC was handled:
    # a node that falls periods behind the controller answers with samples that old
    sync_backlog_median_us: float = 0.0
    sync_backlog_max_us: float = 0.0
    sync_backlog_over_1ms: int = 0    # SYNCs handled more than 1 ms (two periods at 2 kHz) late
    samples_superseded: int = 0       # SYNCs handled a period or more late: latched, no sample
    late_commands: int = 0            # commands that came after their period (placed by SYNC)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def wait_until(deadline_ns: int, busy_wait_ns: int,
               clock: Callable[[], int] = time.monotonic_ns) -> int:
    """Sleep until busy_wait_ns before the deadline, then spin; returns the wake-up time."""
    remaining = deadline_ns - clock()
    if remaining > busy_wait_ns:
        time.sleep((remaining - busy_wait_ns) * 1e-9)
    now = clock()
    while now < deadline_ns:
        now = clock()
    return now


class StopFlag:
    """Set by SIGTERM/SIGINT (installed by `install`), or after an optional duration."""

    def __init__(self) -> None:
        self.stop = False

    def install(self) -> None:
        def handler(signum, frame):
            self.stop = True
        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)


def _periods_to_skip(late_ns: int, period_ns: int, t_ns: int, end_ns: int | None) -> int:
    """Whole periods missed by a wake-up `late_ns` after the deadline t_ns, but none at or
    beyond the end of a run of fixed duration (the physics does not run past the end)."""
    n = late_ns // period_ns
    if end_ns is not None:
        n = min(n, -(-(end_ns - t_ns) // period_ns))
    return n


def serve(emu: Emulator, *, busy_wait_us: float, stop: StopFlag, duration_s: float = 0.0,
          truth: TruthWriter | None = None, warn: Callable[[str], None] | None = None,
          clock: Callable[[], int] = time.monotonic_ns,
          wall: Callable[[], int] = time.time_ns) -> ServeReport:
    """Run the realtime loop until `stop.stop` (or `duration_s` of loop time, if > 0).

    The emulator must have been built with t0_ns on `clock` (its first deadline), and with
    `truth.sink` as its truth_log when `truth` is given: the loop then checks the writer
    every TRUTH_CHECK_NS after advance and reports its first error (also to `warn`).
    An emulator in sync mode runs `serve_sync` instead (busy_wait_us unused)."""
    if getattr(emu, "sync", False):          # fakes of the node may lack it
        return serve_sync(emu, stop=stop, duration_s=duration_s, truth=truth, warn=warn,
                          clock=clock, wall=wall)
    period = emu.period_ns
    half = period // 2
    busy_ns = int(busy_wait_us * 1000)
    t = emu.state.t_ns
    end = t + int(duration_s * 1e9) if duration_s > 0 else None
    next_check = t + TRUTH_CHECK_NS     # by loop time: missed periods count (a loaded machine)
    lateness, work = _RecentNs(), _RecentNs()       # bounded: no growth over a long run
    rep = ServeReport()
    while not stop.stop and (end is None or t < end):
        now = wait_until(t, busy_ns, clock)
        late = now - t
        if late >= period:                      # missed whole cycles: physics only
            for _ in range(_periods_to_skip(late, period, t, end)):
                emu.consume(t)
                emu.advance(t, period)
                t += period
                rep.missed += 1
            continue
        emu.publish(t)
        lateness.add(late)
        if late > 100_000:
            rep.late_over_100us += 1
        busy = clock() - now
        woke = wait_until(t + half, busy_ns, clock)
        emu.consume(t)
        emu.advance(t, period)
        work.add(busy + clock() - woke)
        rep.cycles += 1
        t += period
        if truth is not None and t >= next_check and not rep.truth_writer_error:
            next_check = t + TRUTH_CHECK_NS
            rep.truth_writer_error = truth.check()      # after the work, before t_{k+1}
            if rep.truth_writer_error and warn is not None:
                warn(rep.truth_writer_error)
    return _finish(rep, emu, truth, lateness, work)


def _finish(rep: ServeReport, emu: Emulator, truth: TruthWriter | None, lateness: _RecentNs,
            work: _RecentNs) -> ServeReport:
    if lateness.n:
        rep.lateness_median_us = lateness.median_us()
        rep.lateness_max_us = lateness.max * 1e-3
        rep.work_median_us = work.median_us()
        rep.work_max_us = work.max * 1e-3
    rep.commands = emu.stats.commands
    rep.rejected_frames = int(emu.decoder.counts.sum())
    if truth is not None:
        rep.truth_periods_dropped = int(truth.ring.dropped)
        rep.truth_writer_error = rep.truth_writer_error or truth.check()
    return rep


#: Sync mode: periods without a SYNC after which the node flywheels one period. A SYNC is
#: late by up to a period on a loaded machine (measured here: 1.07 ms at worst between two,
#: p99 0.55 ms); a flywheel that a late SYNC then finds already done costs its sample's
#: freshness, so the node waits 2.5 periods before it decides the controller stalled.
FLYWHEEL_PERIODS = 2.5
#: Sync mode: a SYNC handled this long after its arrival is counted in sync_backlog_over_1ms.
BACKLOG_COUNTED_NS = 1_000_000
#: Sync mode: most periods one SYNC's counter jump may advance (a restarted controller's
#: counter says nothing about the time that passed).
MAX_CATCH_UP = 1000


def serve_sync(emu: Emulator, *, stop: StopFlag, duration_s: float = 0.0,
               truth: TruthWriter | None = None, warn: Callable[[str], None] | None = None,
               clock: Callable[[], int] = time.monotonic_ns,
               wall: Callable[[], int] = time.time_ns) -> ServeReport:
    """Sync mode's event-driven loop (module docstring) until `stop.stop` or `duration_s` of
    node time. Lateness is the wake-up's delay after the SYNC's arrival would have been
    noticed (recv return to handling), work the handling of a SYNC period, the backlog each
    SYNC's handling instant on `wall` less its receive stamp (python-can's `timestamp`, wall
    time; frames without one, or stamped after their handling, are left out)."""
    period = emu.period_ns
    t = emu.state.t_ns
    end = t + int(duration_s * 1e9) if duration_s > 0 else None
    check_every = max(1, TRUTH_CHECK_NS // period)
    lateness, work, backlog = _RecentNs(), _RecentNs(), _RecentNs()
    rep = ServeReport()
    last_wall: int | None = None        # wall time of the last SYNC (None: not started)
    last_counter = 0
    flywheeled = 0                      # periods advanced since the last SYNC without one
    recv = emu.bus.recv
    while not stop.stop and (end is None or t < end):
        due = None if last_wall is None else last_wall + (flywheeled + FLYWHEEL_PERIODS) * period
        msg = recv(0.05 if due is None else max(0.0, (due - clock()) * 1e-9))
        now = clock()
        if msg is None:
            if due is not None and now >= due:
                t = _advance(emu, t, period, rep, truth, check_every, warn)
                rep.flywheel_periods += 1
                flywheeled += 1
            continue
        counter = _sync_counter(emu, msg)
        superseded = False
        waited = (wall() - round(msg.timestamp * 1e9)
                  if counter is not None and msg.timestamp > 0.0 else -1)   # SYNCs only
        if waited >= 0:                               # a stamp on the same wall clock
            backlog.add(waited)
            rep.sync_backlog_over_1ms += waited > BACKLOG_COUNTED_NS
            # the controller sent its next SYNC and read before this one's sample could go
            # out: sent now, it would be read a period late and not fused (stale); the node
            # catches up without it
            superseded = waited >= period
            rep.samples_superseded += superseded
        ahead = 0                   # periods already flywheeled past this SYNC's own
        if counter is not None and last_wall is not None:
            gap = (counter - last_counter) & 0xFFFF
            behind = min(gap - 1 - flywheeled, MAX_CATCH_UP)
            if behind < 0:
                rep.sync_late += 1
                ahead = -behind
            for _ in range(max(0, behind)):
                t = _advance(emu, t, period, rep, truth, check_every, warn)
                rep.flywheel_periods += 1
        if ahead:
            # its period was flywheeled already: the command is latched, but the physics does
            # not advance again (that would put the plant a period ahead of the controller for
            # good) and no sample goes out: the plant is already a period past this SYNC, and
            # a sample of it under this SYNC's tag put the spindle's angle one period ahead of
            # its instant (a 6.7 % speed step in the loop's window: FAULT spindle)
            emu.receive(msg, t, sample=False)
            if counter is not None and emu.synced:
                emu.unsync(ahead)
                last_wall, last_counter, flywheeled = now, counter, ahead - 1
            continue
        emu.receive(msg, t, sample=not superseded)
        if counter is None or not emu.synced:
            continue
        last_wall, last_counter, flywheeled = now, counter, 0
        rep.syncs += 1
        lateness.add(clock() - now)
        t = _advance(emu, t, period, rep, truth, check_every, warn)
        work.add(clock() - now)
        rep.cycles += 1
    if backlog.n:
        rep.sync_backlog_median_us = backlog.median_us()
        rep.sync_backlog_max_us = backlog.max * 1e-3
    rep.late_commands = emu.stats.late_commands
    return _finish(rep, emu, truth, lateness, work)


def _sync_counter(emu: Emulator, msg) -> int | None:
    """The sync_counter of a Sync frame at the node's Sync ID (unchecked: `receive` checks
    it), else None."""
    spec = emu.protocol.specs[MessageKind.SYNC]
    if msg.arbitration_id != spec.arbitration_id or len(msg.data) != spec.length_bytes:
        return None
    return spec.layout.unpack(msg.data)[spec.layout.index("sync_counter")]


def _advance(emu: Emulator, t: int, period: int, rep: ServeReport, truth: TruthWriter | None,
             check_every: int, warn) -> int:
    """One period of physics from t; the truth writer checked every check_every periods."""
    emu.advance(t, period)
    if truth is not None and emu.cycle % check_every == 0 and not rep.truth_writer_error:
        rep.truth_writer_error = truth.check()
        if rep.truth_writer_error and warn is not None:
            warn(rep.truth_writer_error)
    return t + period
