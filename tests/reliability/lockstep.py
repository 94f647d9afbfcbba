"""A lockstep session the tests drive cycle by cycle (no autostart, in-memory log).

The same order as `rtctl.sim.session.run_lockstep`, per cycle k at t_k = k·Δt:

    inject(t_k) → emulator.publish(t_k) → loop.cycle(k, t_k) → emulator.consume → advance

but the test decides when to start (so the loop can stay ARMED), can put extra frames on the
bus between cycles (`inject`), can stall the loop for whole periods while the emulator keeps
running (missed deadlines, as `ControlLoop.run` skips them), and keeps every record and event
in memory (`MemorySink`) and the truth tip and current of every period (`TruthTap`).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable

import can
import numpy as np

from plant_sim.node import Emulator
from rtctl.config import Config
from rtctl.design.schedule import Schedule
from rtctl.recording.record import CYCLE_DTYPE, EVENT_DTYPE, LoopState
from rtctl.runtime.busio import BusIO
from rtctl.runtime.clock import SimClock
from rtctl.runtime.loop import ControlLoop
from rtctl.runtime.safety import Request


class MemorySink:
    """Record sink of the loop: keeps a copy of every record and event; `ok` is `alive()`."""

    def __init__(self) -> None:
        self.records: list = []
        self.events: list = []
        self.ok = True

    def push(self, rec) -> bool:
        self.records.append(rec.copy())
        return True

    def push_event(self, ev) -> bool:
        self.events.append(ev.copy())
        return True

    def alive(self) -> bool:
        return self.ok

    def cycles(self) -> np.ndarray:
        return np.array(self.records, dtype=CYCLE_DTYPE)

    def event_array(self) -> np.ndarray:
        return np.array(self.events, dtype=EVENT_DTYPE)


class TruthTap:
    """Stands in for the emulator's TruthLog: true tip and output current at each t_k."""

    def __init__(self) -> None:
        self.t_ns: list[int] = []
        self.tip_m: list[float] = []
        self.current_A: list[float] = []
        self.mask: list[int] = []

    def append(self, cycle: int, t_ns: int, samples, fault_mask: int) -> None:
        self.t_ns.append(int(t_ns))
        self.tip_m.append(float(samples.tip_m[0]))
        self.current_A.append(float(samples.current_A[-1]))
        self.mask.append(int(fault_mask))

    def close(self) -> None:
        pass


class Lockstep:
    """Controller and emulator on one private virtual bus under a simulated clock."""

    def __init__(self, cfg: Config, sched: Schedule, controller: str = "nonlinear-lqg") -> None:
        self.cfg = cfg
        self.channel = f"rel-{uuid.uuid4().hex}"
        self._buses = [can.Bus(interface="virtual", channel=self.channel,
                               receive_own_messages=False) for _ in range(3)]
        ctrl_bus, emu_bus, self.injector = self._buses
        self.truth = TruthTap()
        self.emu = Emulator(cfg, emu_bus, truth_log=self.truth)
        self.period_ns = self.emu.period_ns
        self.clock = SimClock(0)
        self.sink = MemorySink()
        self.loop = ControlLoop(cfg, sched, BusIO(ctrl_bus, cfg.can), self.clock, self.sink,
                                controller=controller)
        self.k = 0
        self.inject: Callable[[Lockstep, int], None] | None = None   # called before publish
        self.before_cycle: Callable[[Lockstep, int], None] | None = None

    # ---------------------------------------------------------------- driving
    def t_ns(self, k: int | None = None) -> int:
        return (self.k if k is None else k) * self.period_ns

    def step(self, stall: int = 0) -> None:
        """One cycle; with `stall` = m the loop first misses m deadlines (the emulator runs)."""
        emu, period = self.emu, self.period_ns
        for _ in range(stall):
            t = self.t_ns()
            self.clock.advance_to(t)
            if self.inject is not None:
                self.inject(self, t)
            emu.publish(t)
            emu.consume(t)
            emu.advance(t, period)
            self.loop.counters.overruns += 1
            self.k += 1
        t = self.t_ns()
        self.clock.advance_to(t)
        if self.inject is not None:
            self.inject(self, t)
        emu.publish(t)
        if self.before_cycle is not None:
            self.before_cycle(self, t)
        self.loop.cycle(self.k, t, 0, stall > 0)
        emu.consume(t)
        emu.advance(t, period)
        self.k += 1

    def run_until(self, t_s: float) -> None:
        """Cycles while t_k < t_s."""
        while self.t_ns() < round(t_s * 1e9):
            self.step()

    def run_to_rest(self, max_s: float, tail_s: float = 0.005) -> None:
        """Until the loop is safe in DONE/FAULT for `tail_s` (or `max_s` of session time)."""
        tail = int(round(tail_s * 1e9 / self.period_ns))
        while self.t_ns() < round(max_s * 1e9):
            self.step()
            if self.loop.safe and self.state in (LoopState.DONE, LoopState.FAULT):
                tail -= 1
                if tail <= 0:
                    return

    def request(self, req: Request) -> None:
        self.loop.sup.request(req)

    @property
    def state(self) -> LoopState:
        return LoopState(self.loop.sup.state)

    def close(self) -> None:
        self.emu.close()
        for bus in self._buses:
            bus.shutdown()

    def __enter__(self) -> Lockstep:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def limit_violations(cycles: np.ndarray, cfg: Config) -> int:
    """Commands beyond the current limit or the slew limit (independent of rtctl.sim)."""
    cur = cycles["current_cmd_A"]
    lim = cfg.actuator.current_limit_A * (1 + 1e-9)
    dt = np.diff(cycles["t_ns"]).astype(float) * 1e-9
    slew = cfg.actuator.slew_limit_A_per_s * dt * (1 + 1e-9) + 1e-12
    return int(np.sum(~np.isfinite(cur)) + np.sum(np.abs(cur) > lim)
               + np.sum(np.abs(np.diff(cur)) > slew))


def fault_events(ev: np.ndarray) -> np.ndarray:
    return ev[ev["to_state"] == int(LoopState.FAULT)]
