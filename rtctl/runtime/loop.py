"""The fixed-rate loop, once per cycle: read → correct → supervise → command → write, then
predict → record.

The estimator's time update, the learning table and the record come after the command frame
is sent, so the sensor-to-command latency inside a cycle is only read, measurement update,
supervision, feedback and limits (tools/bench_loop.py measures it).

The loop owns time (STYLE #2). `run` sleeps to absolute deadlines k·period on the injected
clock; a cycle that wakes a period or more late skips the missed deadlines (counted as
overruns) and never bursts to catch up. The schedule index follows the deadlines, so skipped
cycles skip schedule samples and time alignment is kept. Lockstep drivers call `cycle`
directly under a simulated clock: the same code, deterministic.

Timing of one cycle k (schedule index j = k − k_start while RUNNING): the measurement y_j is
the newest tip position; the command sent is the setpoint the amplifier reaches at t_{j+1}
(it ramps to it over the period with the linear hold). The record's `position_ref_m` is r_j
(same instant as the measurement); `u_star_A_per_m`, `du_A_per_m`, `field_A_per_m` and
`current_cmd_A` are the setpoint for t_{j+1}.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rtctl.config.schema import Config
from rtctl.design.schedule import Schedule
from rtctl.protocol import REJECT_KINDS, AmplifierMode, AmplifierState
from rtctl.recording.record import (
    CYCLE_DTYPE,
    CYCLE_STRUCT,
    FLAG_SENSOR_FRESH,
    N_REJECT_KINDS,
    LoopState,
    make_event,
)
from rtctl.runtime.busio import BusIO
from rtctl.runtime.clock import wait_for_cycle
from rtctl.runtime.controller import LQGController
from rtctl.runtime.limits import (
    CurrentLimits,
    clamp_current,
    ramp_rate_for,
    ramp_toward_zero,
)
from rtctl.runtime.safety import (
    CycleInputs,
    Fault,
    Request,
    Supervisor,
    Transition,
    fault_code,
)

_RUNNING, _ARMED = LoopState.RUNNING, LoopState.ARMED
_NO_ESTIMATE = (math.nan, math.nan)
_REJECT_PAD = (0,) * (N_REJECT_KINDS - len(REJECT_KINDS))   # spare slots of `rejected`
_U32 = 0xFFFFFFFF                                          # u4 counters wrap, as uint32 do

_MODE_CURRENT = AmplifierMode.CURRENT
_AMP_FAULT = int(AmplifierState.FAULT)

CONTROLLERS = ("nonlinear-lqg", "nonlinear-open", "linear-lq", "linear-lqg",
               "nonlinear-lqg-learning")


@dataclass(slots=True)
class LoopCounters:
    """Counters the status socket and the session report read."""
    cycles: int = 0
    overruns: int = 0
    dropped_records: int = 0
    limit_hits: int = 0
    last_fault: str = ""
    peak_current_A: float = 0.0


class ControlLoop:
    """One controller instance: schedule, estimator, supervisor, bus and record sink."""

    def __init__(self, cfg: Config, sched: Schedule, busio: BusIO, clock, sink, *,
                 controller: str = "nonlinear-lqg", autostart: bool = False,
                 learning=None, block_on_full: bool = False,
                 fault_on_recorder_loss: bool = True) -> None:
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}; use one of "
                             f"{', '.join(CONTROLLERS)}")
        self.cfg = cfg
        self.period_ns = int(round(1e9 / cfg.loop.rate_hz))
        self.ctrl = LQGController(sched, feedback="lqg" in controller)
        self.sup = Supervisor(cfg.safety, fault_on_recorder_loss=fault_on_recorder_loss)
        self.busio = busio
        self.clock = clock
        self.sink = sink
        self.learning = learning
        self.block_on_full = block_on_full
        self.autostart = autostart
        self.limits = CurrentLimits(cfg.actuator.current_limit_A,
                                    cfg.actuator.slew_limit_A_per_s, self.period_ns * 1e-9)
        self.turns = cfg.actuator.turns_per_m
        self._rec_arr = np.zeros(1, dtype=CYCLE_DTYPE)
        self._rec_bytes = self._rec_arr.view(np.uint8)     # CYCLE_STRUCT packs into it
        self._rec = self._rec_arr[0]                        # a view: what the sink gets
        self._inputs = CycleInputs()                        # refilled every cycle
        self._rejections_seen = -1
        self._rejected: tuple[int, ...] = ()
        self.counters = LoopCounters()
        self.current_A = 0.0
        self.k_start = -1
        self.last_k = -1
        self.since_sensor = 1 << 30
        self.ramp_rate_A_per_s = 0.0
        self.hb_every = max(1, int(round(cfg.loop.rate_hz / 100.0)))
        self.lateness_ns = np.zeros(8192, dtype=np.int64)    # recent, for status
        self.lateness_ns.fill(0)        # written once here: no first-touch page fault later
        self.transitions: list[Transition] = []
        self._recorder_ok_cached = True
        self.recorder_check_every = max(1, int(cfg.loop.rate_hz // 20))   # ~20 Hz
        self.on_transition: Callable[[Transition], None] | None = None
        self.tick: Callable[[int], None] | None = None      # daemon housekeeping hook
        self.tick_every = max(1, int(cfg.loop.rate_hz // 100))

    # ------------------------------------------------------------------ time
    def run(self, stop: Callable[[], bool], max_cycles: int | None = None) -> None:
        """Realtime: absolute deadlines, skip-and-count overruns, until stop() or max."""
        period = self.period_ns
        t0 = self.clock.now_ns() + period
        k = 0
        while not stop() and (max_cycles is None or k < max_cycles):
            k, wake, late, skipped = wait_for_cycle(self.clock, t0, k, period)
            self.counters.overruns += int(skipped)
            self.cycle(k, wake, late, skipped > 0)
            k += 1

    # ------------------------------------------------------------------ one cycle
    def cycle(self, k: int, t_ns: int, lateness_ns: int = 0, overrun: bool = False) -> None:
        """Cycle k at loop time t_ns: read, correct, supervise, command, send, predict, record."""
        wall0 = time.perf_counter_ns()
        sup, ctrl = self.sup, self.ctrl
        inp = self.busio.read(t_ns, sup.pending)
        fresh = inp.position_fresh
        self.since_sensor = 0 if fresh else self.since_sensor + 1
        y = inp.position_m if fresh else None
        running = sup.state == _RUNNING
        j = min(k - self.k_start, ctrl.steps) if running else -1   # skipped past the end: done
        innovation = ctrl.correct(j, y) if running else 0.0
        x = self._inputs
        x.t_ns = t_ns
        x.cycles_since_sensor = self.since_sensor
        x.position_m = inp.position_m
        x.amp_age_ns = t_ns - inp.amp_t_ns
        x.amp_faulted = inp.amp_state == _AMP_FAULT
        x.overrun = overrun
        x.missed = k - self.last_k - 1 if overrun and self.last_k >= 0 else 0
        x.innovation_m = innovation
        x.recorder_ok = self._recorder_poll(k)
        x.schedule_done = running and j >= ctrl.steps
        if self.autostart and sup.state == _ARMED:
            sup.request(Request.START)
            self.autostart = False
        for tr in sup.step(x):
            self._enter(tr, k)
        if sup.state == _RUNNING and j < 0:      # started this cycle
            j = 0
            innovation = ctrl.correct(0, y)
        cmd, enable, mode, parts = self._command(j)
        self.busio.send_command(cmd, enable, mode, t_ns)
        if sup.state == _RUNNING:       # after the send: not on the sensor-to-command path
            ctrl.predict(j, parts[1])
            if self.learning is not None:
                self.learning.observe(j, ctrl.reference(j), y)
        if k % self.hb_every == 0:
            self.busio.send_heartbeat(sup.state, fault_code(sup.faults))
        self.current_A = cmd
        self.last_k = k
        c = self.counters
        c.cycles += 1
        if abs(cmd) > c.peak_current_A:
            c.peak_current_A = abs(cmd)
        self.lateness_ns[k % self.lateness_ns.size] = lateness_ns
        self._record(k, t_ns, lateness_ns, wall0, inp, fresh, j, innovation, cmd, parts)
        if self.tick is not None and k % self.tick_every == 0:
            self.tick(k)

    @property
    def safe(self) -> bool:
        """Not energized: current at zero and not ARMED/RUNNING."""
        return self.current_A == 0.0 and self.sup.state not in (LoopState.ARMED,
                                                                 LoopState.RUNNING)

    def status(self) -> dict:
        """Snapshot for `rtctl status` (read from another thread; no locking needed)."""
        n = min(self.counters.cycles, self.lateness_ns.size)
        lat = np.sort(self.lateness_ns[:n]) if n else np.zeros(1, dtype=np.int64)
        return {
            "state": LoopState(self.sup.state).name, "cycles": self.counters.cycles,
            "overruns": self.counters.overruns,
            "dropped_records": self.counters.dropped_records,
            "lateness_us": {"p50": float(lat[len(lat) // 2]) / 1e3,
                            "p99": float(lat[int(len(lat) * 0.99)]) / 1e3,
                            "max": float(lat[-1]) / 1e3},
            "current_A": self.current_A, "faults": int(self.sup.faults),
            "last_fault": self.counters.last_fault,
        }

    def _command(self, j: int):
        """Current command, enable, mode and (u*, δu, c, field, est. tip, est. velocity)."""
        state, ctrl = self.sup.state, self.ctrl
        if state == _RUNNING:
            u_star = ctrl.scheduled_field(j + 1)
            corr = self.learning.correction(j + 1) if self.learning is not None else 0.0
            du = ctrl.feedback_field(j)
            est_p, est_v = ctrl.tip_estimate
            field = u_star + corr + du
            if not math.isfinite(field):
                self._trip(Fault.NONFINITE, "non-finite field command")
                return self._command(j)
            turns = self.turns
            cmd = clamp_current(field / turns, self.current_A, self.limits)
            if abs(cmd * turns - field) > 1e-9 * max(abs(field), 1.0):
                self.counters.limit_hits += 1
            du_applied = cmd * turns - u_star - corr
            return cmd, True, _MODE_CURRENT, (u_star, du_applied, corr, cmd * turns, est_p, est_v)
        est_p, est_v = ctrl.estimate(j) if j >= 0 else _NO_ESTIMATE
        if state == _ARMED:
            cmd = clamp_current(0.0, self.current_A, self.limits)
            return cmd, True, _MODE_CURRENT, (0.0, 0.0, 0.0, cmd * self.turns, est_p, est_v)
        cmd = ramp_toward_zero(self.current_A, self.ramp_rate_A_per_s, self.limits)
        mode = AmplifierMode.RAMP_DOWN if cmd != 0.0 else AmplifierMode.OFF
        return cmd, cmd != 0.0, mode, (0.0, 0.0, 0.0, cmd * self.turns, est_p, est_v)

    def _enter(self, tr: Transition, k: int) -> None:
        if tr.to_state == LoopState.RUNNING:
            self.k_start = k
            self.ctrl.reset()
        if tr.to_state in (LoopState.DONE, LoopState.FAULT, LoopState.IDLE):
            self.ramp_rate_A_per_s = ramp_rate_for(self.current_A, self.cfg.safety.ramp_down_s,
                                                   self.limits)
        if tr.to_state == LoopState.FAULT:
            self.counters.last_fault = tr.cause
            if self.learning is not None:
                self.learning.freeze()
        self.transitions.append(tr)
        self.sink.push_event(make_event(tr.t_ns, k, int(tr.from_state), int(tr.to_state),
                                        tr.cause, tr.cause_code))
        if self.on_transition is not None:
            self.on_transition(tr)

    def _trip(self, bits: int, cause: str) -> None:
        sup = self.sup
        sup.faults |= int(bits)
        tr = Transition(self.clock.now_ns(), sup.state, LoopState.FAULT, cause, int(bits))
        sup.state = LoopState.FAULT
        self._enter(tr, self.counters.cycles)

    def _recorder_poll(self, k: int) -> bool:
        if k % self.recorder_check_every == 0:
            self._recorder_ok_cached = self._recorder_ok()
        return self._recorder_ok_cached

    def _recorder_ok(self) -> bool:
        alive = getattr(self.sink, "alive", None)
        return True if alive is None else bool(alive())

    def _rejected_fields(self) -> tuple[int, ...]:
        """The record's `rejected` values (uint32, wrapping like the field, spare slots 0),
        rebuilt only when the decoder has rejected a frame since the last cycle."""
        decoder = self.busio.decoder
        if decoder.rejections != self._rejections_seen:
            self._rejections_seen = decoder.rejections
            self._rejected = tuple(n & _U32 for n in decoder.counts.tolist()) + _REJECT_PAD
        return self._rejected

    def _record(self, k, t_ns, lateness_ns, wall0, inp, fresh, j, innovation, cmd, parts):
        """Pack the fixed-size record in place (one `CYCLE_STRUCT.pack_into`), hand it over."""
        c = self.counters
        sup = self.sup
        u_star, du, corr, field, est_p, est_v = parts
        CYCLE_STRUCT.pack_into(
            self._rec_bytes, 0, t_ns, k, lateness_ns, time.perf_counter_ns() - wall0,
            inp.position_m, self.ctrl.reference(j) if j >= 0 else 0.0, u_star, du, field, cmd,
            est_p, est_v, innovation, sup.state, sup.faults,
            *self._rejected_fields(), corr,
            FLAG_SENSOR_FRESH if fresh else 0, c.overruns & _U32, c.dropped_records & _U32, j)
        rec = self._rec
        while not self.sink.push(rec):
            if not self.block_on_full or not self._recorder_ok():
                c.dropped_records += 1
                break
            time.sleep(0.0005)
