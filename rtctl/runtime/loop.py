"""The fixed-rate loop, once per cycle: read → requests → correct → field → supervise →
command → write, then predict → record.

Safety is decided in one place, the `Supervisor`: the loop computes the cycle's field first
and hands its finiteness to the supervisor with the other watchdog inputs
(`CycleInputs.nonfinite`); the command is then what the supervisor's new state allows, in the
same cycle (a FAULT ramps from the last finite command, within the current and slew limits).

The estimator's time update, the learning table and the record come after the command frame
is sent, so the sensor-to-command latency inside a cycle is only read, measurement update,
supervision, feedback and limits (tools/bench_loop.py measures it).

The loop owns time: it reads the injected clock once per cycle and passes that same t_ns to
read, update and write; `run` sleeps to absolute deadlines t0 + k·period (no drift from
relative sleeps); a cycle that wakes a period or more late skips the missed deadlines (counted
as overruns) and never bursts to catch up. The schedule index follows the deadlines, so skipped
cycles skip schedule samples and time alignment is kept. Lockstep drivers call `cycle`
directly under a simulated clock: the same code, deterministic.

Timing of one cycle k (schedule index j = k − k_start while RUNNING): the measurement y_j is
the newest tip position; the command sent is the setpoint the amplifier reaches at t_{j+1}
(it ramps to it over the period with the linear hold). The record's `position_ref_m` is r_j
(same instant as the measurement); `u_star_A_per_m`, `du_A_per_m`, `field_A_per_m` and
`current_cmd_A` are the setpoint for t_{j+1}.

Sync mode (can.sync): each cycle begins with a SYNC; the sample read is the one taken on the
previous SYNC and the amplifier applies this cycle's command at the next SYNC, so the sensor
age is one period (plus the conversion time) and the command lands one period later than in
free-running mode: fixed and known, recorded every cycle (`sample_age_s`), and given to the
design as design.delay_s and design.sensor_delay_s (`rtctl.runtime.timing.sync_latencies`).

Look-ahead: the command frame carries the next actuator.lookahead_cycles setpoints of the
schedule (u* + the learning correction + this cycle's feedback, clamped to the current limit)
while RUNNING, so an amplifier whose controller stalls plays them instead of holding.
`lockstep_cycle` injects the stalls of loop.stalls (deterministic, as if the loop lost the CPU).
The loop resumes with the age it measures: a sample older than design.sensor_delay_s by more
than half a period (in sync mode, the one taken on the last SYNC before a stall) is not fused
into the estimate (counted in `stale_samples`, flagged FLAG_SAMPLE_STALE in the record).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rtctl.config import CONTROLLERS
from rtctl.config.schema import Config
from rtctl.design.schedule import Schedule
from rtctl.protocol import REJECT_KINDS, AmplifierMode, AmplifierState
from rtctl.protocol.spec import SPINDLE_REVOLUTION_MODULUS
from rtctl.recording.record import (
    CYCLE_DTYPE,
    FLAG_AMP_LOOKAHEAD,
    FLAG_RESUMED,
    FLAG_SAMPLE_STALE,
    FLAG_SENSOR_FRESH,
    FLAG_SYNC,
    N_REJECT_KINDS,
    LoopState,
    make_event,
    record_packer,
)
from rtctl.runtime.angle_playback import DONE as _DONE
from rtctl.runtime.angle_playback import ORBIT as _ORBIT
from rtctl.runtime.angle_playback import make_playback
from rtctl.runtime.busio import BusIO
from rtctl.runtime.clock import wait_for_cycle
from rtctl.runtime.controller import AngleLQGController, LQGController
from rtctl.runtime.limits import (
    CurrentLimits,
    clamp_current,
    ramp_rate_for,
    ramp_toward_zero,
)
from rtctl.runtime.safety import (
    CycleInputs,
    Request,
    Supervisor,
    Transition,
    fault_code,
)

_RUNNING, _ARMED = LoopState.RUNNING, LoopState.ARMED
_NAN = math.nan
_NAN2 = (math.nan, math.nan)
_REJECT_PAD = (0,) * (N_REJECT_KINDS - len(REJECT_KINDS))   # spare slots of `rejected`
_U32 = 0xFFFFFFFF                                          # u4 counters wrap, as uint32 do
_NO_CORR: tuple[float, ...] = ()                         # no learned corrections this cycle

_MODE_CURRENT = AmplifierMode.CURRENT
_AMP_FAULT = int(AmplifierState.FAULT)



#: The order in which `ControlLoop._record` passes the record's values (field names of
#: CYCLE_DTYPE): the packer built from it writes each value at the field of its name.
RECORD_ORDER = (
    "t_ns", "cycle", "lateness_ns", "compute_ns", "position_meas_m", "position_ref_m",
    "u_star_A_per_m", "du_A_per_m", "field_A_per_m", "current_cmd_A", "est_position_m",
    "est_velocity_m_per_s", "innovation_m", "state", "fault_flags", "rejected",
    "correction_A_per_m", "flags", "overruns", "dropped_records", "schedule_index",
    "sample_age_s", "clock_offset_s", "clock_offset_sigma_s", "lookahead_played",
    "latency_error_s", "latency_error_sigma_s",
)


def parse_stalls(specs: list, rate_hz: float) -> dict[int, int]:
    """loop.stalls ('stall@start_s:cycles') as {first skipped cycle index: cycles}.

    Raises ValueError naming the entry and the expected form."""
    out: dict[int, int] = {}
    for spec in specs:
        text = str(spec)
        try:
            kind, rest = text.split("@", 1)
            start, cycles = rest.split(":", 1)
            start_s, n = float(start), int(cycles)
        except ValueError:
            kind, start_s, n = "", math.nan, 0
        if kind != "stall" or not 0.0 <= start_s <= 1e9 or not 1 <= n <= 1000:
            raise ValueError(f"loop.stalls: {text!r} is not 'stall@start_s:cycles' with "
                             f"0 <= start_s <= 1e9 and 1 <= cycles <= 1000, e.g. 'stall@0.2:3'")
        out[int(round(start_s * rate_hz))] = n
    return out


def latency_harm_limit_s(safety, sched: Schedule) -> float:
    """The latency error (s) that costs safety.latency_error_limit_m of tracking on this
    schedule: the limit over the RMS slope of the nominal output (inf for a still one; an
    orbit schedule: its revolution's slope at the nominal speed)."""
    if getattr(sched, "layout", "time") == "orbit":
        from rtctl.design.playback import COL
        v = np.asarray(sched.orbit_coeffs, dtype=float)[..., 0, COL["v_meas_star_m_per_s"]]
        slope = float(np.sqrt(np.mean(np.square(v))))
        return safety.latency_error_limit_m / slope if slope > 0 else math.inf
    y = np.asarray(sched.y_meas_star_m, dtype=float)
    if y.size < 2:
        return math.inf
    slope = float(np.sqrt(np.mean(np.square(np.diff(y) * sched.rate_hz))))
    return safety.latency_error_limit_m / slope if slope > 0 else math.inf


@dataclass(slots=True)
class CommandParts:
    """What the cycle's command is made of (refilled every cycle, like `CycleInputs`):
    u*_{j+1}, the feedback really applied after the limits, the learning correction and the
    total field (A/m), and the estimated tip position (m) and velocity (m/s) at t_j."""
    u_star_A_per_m: float = 0.0
    du_A_per_m: float = 0.0
    correction_A_per_m: float = 0.0
    field_A_per_m: float = 0.0
    est_position_m: float = _NAN
    est_velocity_m_per_s: float = _NAN


class LatenessWindow:
    """The lateness of the most recent executed cycles, for `status` (written every cycle).

    Slot n mod size holds the n-th executed cycle's lateness (a running count, not the cycle
    index: skipped deadlines leave no slot stale or zero); `recent()` returns exactly the
    valid samples, min(n, size) of them. The slots are written once at construction so that
    no cycle pays a first-touch page fault."""

    __slots__ = ("ns", "n", "_mask")

    def __init__(self, size: int = 8192) -> None:
        if size < 1 or size & (size - 1):
            raise ValueError(f"lateness window size must be a power of two, got {size}")
        self.ns = np.zeros(size, dtype=np.int64)
        self.ns.fill(0)
        self.n = 0
        self._mask = size - 1

    def add(self, lateness_ns: int) -> None:
        self.ns[self.n & self._mask] = lateness_ns
        self.n += 1

    def recent(self) -> np.ndarray:
        """The valid samples (order within the window is not kept)."""
        return self.ns[:self.n] if self.n < self.ns.size else self.ns


@dataclass(slots=True)
class LoopCounters:
    """Counters the status socket and the session report read."""
    cycles: int = 0
    overruns: int = 0
    dropped_records: int = 0
    limit_hits: int = 0
    last_fault: str = ""
    peak_current_A: float = 0.0
    stale_samples: int = 0       # samples older than the design's age + half a period
    commands_withheld: int = 0   # commands not sent: the cycle ended past the next deadline
    rt_yields: int = 0           # deadlines skipped on purpose under the RT throttling cap


class ControlLoop:
    """One controller instance: schedule, estimator, supervisor, bus and record sink."""

    def __init__(self, cfg: Config, sched: Schedule, busio: BusIO, clock, sink, *,
                 controller: str = "nonlinear-lqg", autostart: bool = False,
                 learning=None, block_on_full: bool = False,
                 fault_on_recorder_loss: bool = True, compiled_core: bool = True) -> None:
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {controller!r}; use one of "
                             f"{', '.join(CONTROLLERS)}")
        self.cfg = cfg
        self.period_ns = int(round(1e9 / cfg.loop.rate_hz))
        self.angle = None                   # angle-synchronous playback (orbit schedules)
        if getattr(sched, "layout", "time") == "orbit":
            self.angle = make_playback(
                sched, encoder_counts=cfg.reference.encoder_counts,
                revolution_wrap=SPINDLE_REVOLUTION_MODULUS[bool(cfg.can.fd)],
                rpm=cfg.reference.rpm, duration_s=cfg.reference.duration_s,
                compiled=compiled_core)
            self.ctrl = AngleLQGController(sched, feedback="lqg" in controller)
        else:
            self.ctrl = LQGController(sched, feedback="lqg" in controller)
        self.sup = Supervisor(cfg.safety, fault_on_recorder_loss=fault_on_recorder_loss,
                              latency_band_s=getattr(cfg.design, "delay_uncertainty_s", 0.0),
                              latency_harm_limit_s=latency_harm_limit_s(cfg.safety, sched))
        self.busio = busio
        self.clock = clock
        self.sink = sink
        self.learning = learning
        self.block_on_full = block_on_full
        self.autostart = autostart
        self._angle_wait = 0                        # ARMED cycles autostart waited for an angle
        #: the angle is a sensor: autostart waits for it, and RUNNING plays on an extrapolated
        #: one, for at most safety.sensor_timeout_cycles
        self._angle_timeout = int(cfg.safety.sensor_timeout_cycles)
        self.since_angle = 1 << 30                  # cycles since the last fresh angle
        self.limits = CurrentLimits(cfg.actuator.current_limit_A,
                                    cfg.actuator.slew_limit_A_per_s, self.period_ns * 1e-9)
        self.turns = cfg.actuator.turns_per_m
        self._rec_arr = np.zeros(1, dtype=CYCLE_DTYPE)
        self._rec_bytes = self._rec_arr.view(np.uint8)     # the packer writes into it
        self._rec = self._rec_arr[0]                        # a view: what the sink gets
        self._pack = record_packer(CYCLE_DTYPE, RECORD_ORDER)
        self._inputs = CycleInputs()                        # refilled every cycle
        self._parts = CommandParts()                        # refilled every cycle
        self._rejections_seen = -1
        self._rejected: tuple[int, ...] = ()
        self.counters = LoopCounters()
        self.current_A = 0.0                 # the command sent last cycle, c_{k−1}
        self._cmd_prev_A = 0.0               # c_{k−2}
        self._cmd_prev2_A = 0.0              # c_{k−3}
        self._next_A = (0.0, 0.0, 0.0)       # first look-ahead of frames k−1, k−2, k−3
        self.k_start = -1
        self.last_k = -1
        self.since_sensor = 1 << 30
        self.ramp_rate_A_per_s = 0.0
        self.hb_every = max(1, int(round(cfg.loop.rate_hz / 100.0)))
        self.lateness = LatenessWindow(8192)                  # recent, for status
        self.transitions: list[Transition] = []
        self._recorder_ok_cached = True
        self.recorder_check_every = max(1, int(cfg.loop.rate_hz // 20))   # ~20 Hz
        self.on_transition: Callable[[Transition], None] | None = None
        self.tick: Callable[[int], None] | None = None      # daemon housekeeping hook
        self.tick_every = max(1, int(cfg.loop.rate_hz // 100))
        self.sync = bool(cfg.can.sync)
        self.n_lookahead = min(int(cfg.actuator.lookahead_cycles), busio.lookahead_capacity)
        self._la_sent: tuple[float, ...] = ()      # look-ahead of the last command frame
        #: angle learning: this cycle's corrections of the setpoint and its look-ahead
        self._corr_ahead: list[float] | tuple[float, ...] = _NO_CORR
        self._la_band = (0.0, 0.0)                 # ... of the frame before the last gap
        self._la_band_until = -1
        self._age_ns = _NAN                        # age of the newest sample when read
        self._lat = _NAN2                          # (δ̂, σ) of the latency-error estimate
        self._age_t_ns = 0
        self._t_grid_ns = 0                        # this cycle's instant on sync mode's grid
        self._stamp_ns = _NAN                      # its stamp, unwrapped (free-running)
        self.stalls = parse_stalls(cfg.loop.stalls, cfg.loop.rate_hz)
        self._stall_left = 0
        self._stall_skipped = 0
        self.stalled_cycles = 0
        # A sample older than the designed age by more than half a period (e.g. the last one
        # taken before a stall in sync mode) is not fused: the estimator predicts over it.
        self.stale_age_ns = (getattr(cfg.design, "sensor_delay_s", 0.0) * 1e9
                             + 0.5 * self.period_ns)
        self._sensor_delay_ns = getattr(cfg.design, "sensor_delay_s", 0.0) * 1e9
        #: a command still unsent this long after its cycle's deadline is withheld (`cycle`)
        self._withhold_after_ns = 2 * self.period_ns
        #: realtime: the CPU share kept under the kernel's RT throttling (set by the daemon)
        self.rt_budget = None
        self._conversion_ns = getattr(cfg.can, "sensor_conversion_s", 0.0) * 1e9

    # ------------------------------------------------------------------ time
    def run(self, stop: Callable[[], bool], max_cycles: int | None = None) -> None:
        """Realtime: absolute deadlines, skip-and-count overruns, until stop() or max. With
        `rt_budget` (SCHED_FIFO under the kernel's RT throttling) a deadline may be skipped
        on purpose to stay under the cap (`rtctl.runtime.rt_budget`): counted as an overrun,
        the cycle after it runs as after any missed deadline."""
        period, clock, budget = self.period_ns, self.clock, self.rt_budget
        t0 = clock.now_ns() + period
        k = 0
        yielded = False
        while not stop() and (max_cycles is None or k < max_cycles):
            k, wake, late, skipped = wait_for_cycle(clock, t0, k, period)
            self.counters.overruns += int(skipped) + yielded
            self.cycle(k, wake, late, skipped > 0 or yielded)
            k += 1
            if budget is not None:
                yielded, clock.busy_wait_ns = budget.after_cycle(clock.now_ns())
                if yielded:
                    self.counters.rt_yields += 1
                    k += 1

    def lockstep_cycle(self, k: int, t_ns: int) -> bool:
        """Cycle k under a simulated clock, or nothing when an injected stall (loop.stalls)
        covers it: the first cycle after a stall runs as a realtime loop would after waking
        late (the skipped deadlines counted as overruns). Returns whether the cycle ran."""
        n = self.stalls.get(k)
        if n is not None:
            self._stall_left = max(self._stall_left, n)
        if self._stall_left > 0:
            self._stall_left -= 1
            self._stall_skipped += 1
            self.stalled_cycles += 1
            return False
        skipped, self._stall_skipped = self._stall_skipped, 0
        self.counters.overruns += skipped
        self.cycle(k, t_ns, 0, skipped > 0)
        return True

    # ------------------------------------------------------------------ one cycle
    def cycle(self, k: int, t_ns: int, lateness_ns: int = 0, overrun: bool = False) -> None:
        """Cycle k at loop time t_ns: read, requests, correct, field, supervise, command,
        send, predict, record. Every transition is stamped (k, t_ns)."""
        wall0 = time.perf_counter_ns()
        sup, ctrl = self.sup, self.ctrl
        # sync mode's clock is the SYNC grid (the deadlines): ages, the spindle's instants
        # and the angle a cycle plays are taken there, whatever this cycle's lateness
        self._t_grid_ns = t_grid = t_ns - lateness_ns if self.sync else t_ns
        inp = self._read(k, t_ns, t_grid)
        fresh = inp.position_fresh
        angle = self.angle
        if angle is not None:
            if inp.angle_fresh:
                t_inst = self._age_t_ns - int(self._angle_age_ns())     # on the loop clock
                s = self._stamp_ns      # the sensor's timeline (NaN in sync mode: the loop's)
                s = t_inst if s != s else int(s)
                angle.tracker.sample(inp.encoder_count, inp.spindle_revolution, s, t_inst - s)
                self.since_angle = 0
            else:
                self.since_angle += 1
        stale = fresh and self._age_ns > self.stale_age_ns     # NaN (unknown) is not stale
        usable = fresh and not stale            # the sensor watchdog counts usable samples
        self.since_sensor = 0 if usable else self.since_sensor + 1
        y = inp.position_m if usable else None
        x = self._inputs
        x.t_ns = t_ns
        # autostart waits for the angle an angle-synchronous part needs (a realtime
        # session's first encoder samples may come cycles after ARMED: a start then was FAULT
        # spindle at once), at most safety.sensor_timeout_cycles; the band is judged at START
        if self.autostart and sup.state == _ARMED and angle is not None and not angle.known:
            self._angle_wait += 1
        if self.autostart and sup.state == _ARMED and (
                angle is None or angle.known or self._angle_wait > self._angle_timeout):
            sup.request(Request.START)
            self.autostart = False
        for tr in sup.requests(x):       # a start takes effect in this cycle
            self._enter(tr, k)
        running = sup.state == _RUNNING
        j = min(k - self.k_start, ctrl.steps) if running else -1   # skipped past the end: done
        spindle_ok = True
        if angle is not None and running:
            # None: no speed, or outside the band; or no fresh angle for longer than the
            # sensor's timeout while the positions come on (classic CAN's SpindleAngle frames
            # stopped: an angle extrapolated on and on drifts off the part with the speed;
            # with the positions gone too the sensor's own timeout is the fault)
            lost = self.since_angle > self._angle_timeout >= self.since_sensor
            row = None if lost else angle.at_cycle(t_grid)
            spindle_ok = row is not None
            if spindle_ok:
                ctrl.row = row
            done = angle.phase == _DONE or not spindle_ok
        else:
            done = j >= ctrl.steps
        innovation = ctrl.correct(j, y) if running and spindle_ok else 0.0
        if running and not done:
            field = self._field(j)
        else:
            field = 0.0
            self._corr_ahead = _NO_CORR
        x.cycles_since_sensor = self.since_sensor
        x.position_m = inp.position_m
        x.amp_age_ns = t_ns - inp.amp_t_ns
        x.amp_faulted = inp.amp_state == _AMP_FAULT
        x.overrun = overrun
        x.missed = k - self.last_k - 1 if overrun and self.last_k >= 0 else 0
        if x.missed > 0 and self._la_sent:
            self._note_gap(k)
        x.innovation_m = innovation
        if running:
            self._lat = lat = ctrl.latency_error_s     # read once: recorded and supervised
            x.latency_error_s = ctrl.confident_latency_error_s(*lat) if ctrl.feedback else 0.0
        else:
            self._lat = _NAN2
            x.latency_error_s = 0.0
        x.nonfinite = not math.isfinite(field)
        x.recorder_ok = self._recorder_poll(k)
        x.schedule_done = running and done and spindle_ok
        x.spindle_ok = spindle_ok
        x.tx_errors_in_row = self.busio.tx_errors_in_row
        if inp.amp_fresh:                # the sample reflects commands already sent
            self._amp_band(x, inp.amp_current_A, k)
        else:
            x.amp_fresh = False
        for tr in sup.supervise(x):
            self._enter(tr, k)
        cmd, enable, mode = self._command(j, field)
        la = (self._lookahead(j, cmd) if self.n_lookahead and sup.state == _RUNNING else ())
        # A cycle that lost the CPU after its SYNC and its read ends past the next deadline:
        # the next cycle skips it, its command would be latched periods late and restart
        # the amplifier's look-ahead from setpoints already played (a 3.8 ms stall put the
        # tip 40 µm off: FAULT innovation). Withheld, the amplifier plays on the last
        # frame's look-ahead, which holds exactly those periods; the next cycle sends anew.
        if self.clock.now_ns() - (t_ns - lateness_ns) >= self._withhold_after_ns:
            self.counters.commands_withheld += 1
            la = self._la_sent
        else:
            self._la_sent = la
            self.busio.send_command(cmd, enable, mode, t_ns, la)
        parts = self._parts
        if sup.state == _RUNNING and spindle_ok:   # after the send: off the sensor-to-command path
            ctrl.predict(j, parts.du_A_per_m)
            if self.learning is not None:
                if angle is None:
                    self.learning.observe(j, ctrl.reference(j), y)
                elif angle.phase == _ORBIT:
                    self.learning.observe_at(angle.phi, ctrl.reference(j), y)
        if k % self.hb_every == 0:
            self.busio.send_heartbeat(sup.state, fault_code(sup.faults))
        self._cmd_prev2_A = self._cmd_prev_A
        self._cmd_prev_A = self.current_A
        self.current_A = cmd
        self._next_A = (la[0] if la else cmd, *self._next_A[:2])
        self.last_k = k
        c = self.counters
        c.cycles += 1
        if abs(cmd) > c.peak_current_A:
            c.peak_current_A = abs(cmd)
        self.lateness.add(lateness_ns)
        self.counters.stale_samples += stale
        self._record(k, t_ns, lateness_ns, wall0, inp, fresh, j, innovation, cmd, parts,
                     overrun, stale)
        if self.tick is not None and k % self.tick_every == 0:
            self.tick(k)

    def _amp_band(self, x: CycleInputs, measured_A: float, k: int) -> None:
        """Fill the amplifier-tracking inputs: the sample and the band of the commands sent
        in the three cycles before this one (the amplifier reaches c_{k−1} at t_k, ramping
        from c_{k−2}; one more period allows for the frame's age; in sync mode the command
        lands a period later, still inside the band). For three cycles after skipped
        deadlines the band also holds the look-ahead the amplifier may have played; always,
        the first look-ahead of those three frames (a command that arrives after the
        amplifier's period has begun is replaced by the previous frame's first look-ahead)."""
        a, b, c = self.current_A, self._cmd_prev_A, self._cmd_prev2_A
        n1, n2, n3 = self._next_A
        x.amp_fresh = True
        x.amp_current_A = measured_A
        lo, hi = min(a, b, c, n1, n2, n3), max(a, b, c, n1, n2, n3)
        if k <= self._la_band_until:
            lo, hi = min(lo, self._la_band[0]), max(hi, self._la_band[1])
        x.cmd_lo_A = lo
        x.cmd_hi_A = hi

    def _read(self, k: int, t_ns: int, t_grid_ns: int):
        """SYNC first in sync mode, then the bus; keeps the newest sample's age (sync mode:
        on the SYNC grid, t_grid_ns the cycle's deadline)."""
        if self.sync:
            self.busio.send_sync(k, t_grid_ns)
        inp = self.busio.read(t_ns, self.sup.pending, t_grid_ns)
        if inp.position_fresh:
            self._age_ns, self._age_t_ns = inp.sample_age_ns, t_grid_ns
            self._stamp_ns = inp.sample_stamp_ns
        return inp

    def _note_gap(self, k: int) -> None:
        """After skipped deadlines the amplifier may have played the last frame's look-ahead:
        keep its range in the tracking band for three cycles (four in sync mode, where the
        first command after the gap lands a period later)."""
        self._la_band = (min(self._la_sent), max(self._la_sent))
        self._la_band_until = k + (4 if self.sync else 3)

    def _lookahead(self, j: int, cmd_A: float) -> tuple[float, ...]:
        """RUNNING: the setpoints for t_{j+2} … t_{j+1+n} (A): u* + learning correction +
        this cycle's feedback δu (held), clamped to the current limit; past the schedule's end
        the last setpoint repeats. Angle-synchronous: u* of the rows the spindle reaches at
        the estimated speed."""
        ctrl, parts, angle = self.ctrl, self._parts, self.angle
        du, turns, lim = parts.du_A_per_m, self.turns, self.limits.current_limit_A
        if angle is not None:        # the spindle's rows and this cycle's corrections at once
            return angle.currents_ahead(self.n_lookahead, self._corr_ahead, du, turns, lim)
        out, last = [], cmd_A
        for i in range(2, self.n_lookahead + 2):
            if j + i <= ctrl.steps:
                u = ctrl.scheduled_field(j + i) + du
                if self.learning is not None:
                    u += self.learning.correction(j + i)
                last = min(max(u / turns, -lim), lim)
            out.append(last)
        return tuple(out)

    @property
    def latency_estimate_s(self) -> tuple[float, float]:
        """(δ̂, σ) (s) of the last RUNNING cycle: how much longer the loop's latency is than
        designed, as the controller estimates it (`LQGController.latency_error_s`)."""
        return self._lat

    @property
    def safe(self) -> bool:
        """Not energized: current at zero and not ARMED/RUNNING."""
        return self.current_A == 0.0 and self.sup.state not in (LoopState.ARMED,
                                                                 LoopState.RUNNING)

    def status(self) -> dict:
        """Snapshot for `rtctl status` (read from another thread; no locking needed)."""
        recent = self.lateness.recent()
        lat = np.sort(recent) if recent.size else np.zeros(1, dtype=np.int64)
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

    def _field(self, j: int) -> float:
        """RUNNING, j < steps: the field for t_{j+1} before the limits (A/m), u*_{j+1} + the
        learning correction + δu = −K δx̂ (Eq. 50); leaves its parts and the estimate in
        `_parts`. May be non-finite: the supervisor decides what that means."""
        ctrl, parts, angle = self.ctrl, self._parts, self.angle
        u_star = ctrl.scheduled_field(j + 1)
        if self.learning is None:
            corr = 0.0
        elif angle is None:
            corr = self.learning.correction(j + 1)
        else:       # the setpoint's and the look-ahead's at once (`_lookahead` reads them)
            self._corr_ahead = c = self.learning.corrections_ahead(
                angle.phi, angle.step_rad, 1 + self.n_lookahead, angle.learning_weight())
            corr = c[0]
        du = ctrl.feedback_field(j)
        parts.u_star_A_per_m = u_star
        parts.correction_A_per_m = corr
        parts.est_position_m, parts.est_velocity_m_per_s = ctrl.tip_estimate
        return u_star + corr + du

    def _command(self, j: int, field: float) -> tuple[float, bool, AmplifierMode]:
        """Current command, enable and mode the supervisor's state allows (fills `_parts`):
        RUNNING the field clamped to the current and slew limits, ARMED zero, otherwise the
        ramp to zero from the last command."""
        state, parts = self.sup.state, self._parts
        turns = self.turns
        if state == _RUNNING:            # the field is finite: the supervisor checked it
            cmd = clamp_current(field / turns, self.current_A, self.limits)
            applied = cmd * turns
            if abs(applied - field) > 1e-9 * max(abs(field), 1.0):
                self.counters.limit_hits += 1
            parts.du_A_per_m = applied - parts.u_star_A_per_m - parts.correction_A_per_m
            parts.field_A_per_m = applied
            return cmd, True, _MODE_CURRENT
        parts.u_star_A_per_m = parts.du_A_per_m = parts.correction_A_per_m = 0.0
        if j >= 0:
            parts.est_position_m, parts.est_velocity_m_per_s = self.ctrl.estimate(j)
        else:
            parts.est_position_m = parts.est_velocity_m_per_s = _NAN
        if state == _ARMED:
            cmd = clamp_current(0.0, self.current_A, self.limits)
            parts.field_A_per_m = cmd * turns
            return cmd, True, _MODE_CURRENT
        cmd = ramp_toward_zero(self.current_A, self.ramp_rate_A_per_s, self.limits)
        parts.field_A_per_m = cmd * turns
        return cmd, cmd != 0.0, AmplifierMode.RAMP_DOWN if cmd != 0.0 else AmplifierMode.OFF

    def _angle_age_ns(self) -> float:
        """How long ago (ns) the newest sample's encoder was latched: at the sample's instant,
        its trigger (the position's conversion time, can.sensor_conversion_s, makes the
        position older than that, not the angle). Sync mode: the SYNC's age, measured;
        free-running: the design's sensor latency less the conversion time, plus what the
        stamps show beyond their floor (the offset filter absorbs a constant latency,
        `rtctl.runtime.timing`). That excess is kept with its sign: the age is measured at the
        cycle's deadline, and a late cycle reads samples that arrived after it (a negative
        excess; clamping it at zero put those samples' instants up to the lateness late).
        The tracker's speed comes from the stamps (`SpindleTracker`); this age places the
        newest sample on the loop clock for the extrapolation."""
        age = self._age_ns
        if self.sync:
            known = age if math.isfinite(age) else self._sensor_delay_ns
            return known - self._conversion_ns
        extra = age - self.busio.age_floor_ns if math.isfinite(age) else 0.0
        return self._sensor_delay_ns - self._conversion_ns + extra

    def _enter(self, tr: Transition, k: int) -> None:
        if tr.to_state == LoopState.RUNNING:
            self.k_start = k
            self.ctrl.reset()
            if self.angle is not None:
                self.angle.reset()
                if self.angle.known:
                    self.angle.start(self._t_grid_ns)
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

    def _record(self, k, t_ns, lateness_ns, wall0, inp, fresh, j, innovation, cmd, parts,
                resumed, stale):
        """Pack the fixed-size record in place (one packer call, values in RECORD_ORDER and
        written at the fields of those names), hand it over."""
        c = self.counters
        sup = self.sup
        flags = ((FLAG_SENSOR_FRESH if fresh else 0) | (FLAG_SYNC if self.sync else 0)
                 | (FLAG_AMP_LOOKAHEAD if inp.amp_lookahead_active else 0)
                 | (FLAG_RESUMED if resumed else 0) | (FLAG_SAMPLE_STALE if stale else 0))
        age_s = (self._age_ns + (self._t_grid_ns - self._age_t_ns)) * 1e-9
        self._pack(
            self._rec_bytes, t_ns, k, lateness_ns, time.perf_counter_ns() - wall0,
            inp.position_m, self.ctrl.reference(j) if j >= 0 else 0.0, parts.u_star_A_per_m,
            parts.du_A_per_m, parts.field_A_per_m, cmd, parts.est_position_m,
            parts.est_velocity_m_per_s, innovation, sup.state, sup.faults,
            self._rejected_fields(), parts.correction_A_per_m, flags, c.overruns & _U32,
            c.dropped_records & _U32, j, age_s, inp.clock_offset_ns * 1e-9,
            inp.clock_offset_sigma_ns * 1e-9, inp.amp_lookahead_played, *self._lat)
        rec = self._rec
        while not self.sink.push(rec):
            if not self.block_on_full or not self._recorder_ok():
                c.dropped_records += 1
                break
            time.sleep(0.0005)
