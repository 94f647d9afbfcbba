"""Simulation sessions: the controller and the emulator together on one bus.

Lockstep (default): both ends on python-can's in-process `virtual` bus under one simulated
clock. Per cycle k at t_k = k·Δt:

    emulator.publish(t_k)  →  loop.cycle(k, t_k)  →  emulator.consume(t_k)  →  emulator.advance

so the sensor frame of t_k is what the controller reads, and the command it sends is the
setpoint the amplifier reaches at t_{k+1}. In sync mode (can.sync) the controller's SYNC is the
clock of the bus:

    loop.cycle(k, t_k) [SYNC k first]  →  emulator.consume(t_k) [on SYNC k: latch the command
    received after SYNC k−1, sample, publish]  →  emulator.advance

so the sample read in cycle k is the one taken on SYNC k−1 and the command sent in cycle k is
applied from SYNC k+1: both one period, fixed. Injected controller stalls (loop.stalls) skip
`loop.cycle` for their cycles (`ControlLoop.lockstep_cycle`) while the plant runs on.
The same `ControlLoop` code runs as in `rtctl run`;
only the clock is simulated, so a session is deterministic and faster than real time. The
controller's log goes through the recorder process as in the daemon (with back-pressure
instead of drops, since nothing here is realtime); the emulator writes its truth log.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can

from plant_sim.node import Emulator
from plant_sim.truth_factory import make_truth
from plant_sim.truthlog import TruthLog
from rtctl import __version__
from rtctl.config import Config, config_to_toml
from rtctl.design.schedule import Schedule
from rtctl.recording.reader import CONTROLLER_LOG, TRUTH_LOG
from rtctl.recording.record import LoopState
from rtctl.recording.recorder import RecorderConfig, RecorderHandle
from rtctl.recording.writer import SessionInfo
from rtctl.runtime.busio import BusIO
from rtctl.runtime.clock import SimClock
from rtctl.runtime.loop import ControlLoop


@dataclass
class SessionResult:
    """Where the logs are and what the loop counted (metrics come from the logs)."""
    log_dir: Path
    controller_log: Path
    truth_log: Path
    cycles: int
    start_cycle: int
    final_state: str
    overruns: int
    dropped_records: int
    limit_hits: int
    transitions: list = field(default_factory=list)
    stepping_s: float = 0.0           # wall time of the cycles alone (no start-up, no report)


def session_cycles(cfg: Config, sched: Schedule) -> int:
    """Cycles to run: arm + schedule + ramp-down + a short tail. An angle-synchronous
    (orbit) schedule ends when the spindle has turned the part: up to a revolution to its
    first index, the part, up to a revolution to the ramp-out's index and the ramp-out, at
    the slowest speed of its band (the session ends earlier, when the loop is done)."""
    rate = cfg.loop.rate_hz
    tail = int(round((cfg.safety.ramp_down_s + 0.01) * rate))
    if getattr(sched, "layout", "time") == "orbit":
        ref = cfg.reference
        slowest_rev_s = 60.0 / (ref.rpm * (1.0 - ref.rpm_band))
        steps = int(math.ceil((ref.duration_s + 2.0 * slowest_rev_s + ref.ramp_s) * rate))
        return steps + 4 + tail
    return sched.steps + 4 + tail


def run_lockstep(cfg: Config, sched: Schedule, log_dir: Path, *,
                 controller: str = "nonlinear-lqg", rerun: str = "",
                 cycles: int | None = None, learning=None,
                 progress: Callable[[int, int], None] | None = None) -> SessionResult:
    """Run one lockstep session; writes controller.mcap and truth.mcap into log_dir."""
    log_dir.mkdir(parents=True, exist_ok=True)
    channel = f"rtctl-sim-{uuid.uuid4().hex}"
    bus_ctrl = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    bus_emu = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    toml = config_to_toml(cfg)
    plant = make_truth(cfg)
    truth = TruthLog(log_dir / TRUTH_LOG, plant, config_toml=toml,
                     session={"controller": controller, "mode": "lockstep"})
    emu = Emulator(cfg, bus_emu, truth_log=truth, plant=plant)
    session = SessionInfo(config_toml=toml, schedule_hash=sched.content_hash,
                          extra={"controller": controller, "mode": "lockstep",
                                 "rtctl": __version__})
    rec = RecorderHandle(RecorderConfig(path=log_dir / CONTROLLER_LOG,
                                        flush_period_s=cfg.log.flush_s, session=session,
                                        rerun=rerun, rerun_every=cfg.log.rerun_decimation,
                                        ring_capacity=1 << 15,
                                        start_method="forkserver"))
    clock = SimClock(0)
    loop = None
    try:
        rec.start()
        loop = ControlLoop(cfg, sched, BusIO(bus_ctrl, cfg.can), clock, rec,
                           controller=controller, autostart=True, learning=learning,
                           block_on_full=True)
        total = cycles or session_cycles(cfg, sched)
        period = emu.period_ns
        tail = int(round(0.005 * cfg.loop.rate_hz))      # let the plant settle, 5 ms
        t_wall = time.perf_counter()
        sync = cfg.can.sync
        for k in range(total):
            t = k * period
            clock.advance_to(t)
            if not sync:
                emu.publish(t)
            loop.lockstep_cycle(k, t)
            emu.consume(t)
            emu.advance(t, period)
            if progress is not None and k % 500 == 0:
                progress(k, total)
            if loop.safe and loop.sup.state in (LoopState.DONE, LoopState.FAULT):
                tail -= 1
                if tail <= 0:
                    break
        stepping = time.perf_counter() - t_wall
    finally:
        stats = rec.stop(timeout_s=30.0)
        emu.close()
        bus_ctrl.shutdown()
        bus_emu.shutdown()
    return SessionResult(log_dir, log_dir / CONTROLLER_LOG, log_dir / TRUTH_LOG,
                         loop.counters.cycles if loop else 0, loop.k_start if loop else -1,
                         loop.sup.state.name if loop else "IDLE",
                         loop.counters.overruns if loop else 0,
                         stats.cycles_dropped, loop.counters.limit_hits if loop else 0,
                         list(loop.transitions) if loop else [], stepping)
