"""States and safety: IDLE → ARMED → RUNNING → DONE, FAULT from any state, latched.

The supervisor sits in the loop's path and always wins: it is the one place that decides
faults. Every cycle it turns the watchdog inputs (`CycleInputs`, including the finiteness of
the field the loop computed this cycle) into fault bits and transitions, each with its cause,
stamped with the cycle's own t_ns. The loop then commands, in the same cycle, what the state
allows: zero current (IDLE), zero with the amplifier enabled (ARMED), the schedule plus
feedback (RUNNING), and a ramp to zero followed by disable (DONE, FAULT).

Transitions
- IDLE → ARMED   when a valid sensor frame is recent, the amplifier heartbeat is recent, the
                 amplifier is not in fault, the reading is inside the envelope, the cycle is
                 on time and the recorder is alive (re-arming after a clear also waits for
                 this, so a clear during the fault's cause stays IDLE).
- ARMED → RUNNING on a start request (`--autostart`, Control frame, `rtctl start`).
- RUNNING → DONE at the end of the schedule or on a stop request.
- any → FAULT    on a fault bit (ARMED, RUNNING: all checks; IDLE, DONE: none — IDLE is
                 "not ready", DONE is at zero).  FAULT is latched until a clear request,
                 which returns to IDLE.
- DONE → IDLE    on an arm request (to play the schedule again).

Checks beyond the sensor and the timing
- TX_FAILED      more than `max_tx_errors_in_row` sends refused by the bus in a row (bus-off,
                 a full transmit queue): the amplifier no longer hears the loop.
- AMP_TRACKING   the amplifier's measured current (AmplifierStatus, ~100 Hz) outside the band
                 of the commands it can be following, widened by `amp_tracking_tolerance_A`,
                 at samples spanning at least `amp_tracking_cycles` cycles with no good sample
                 between (the amplifier ramps to each setpoint over one period, and a status
                 frame is a period or two old when read: the band is the last three commands
                 sent, c_{k−3} … c_{k−1}, never the command of the cycle reading it). Only
                 ARMED and RUNNING are checked (energized); a ramp-down is not.
- LATENCY        the loop's latency differs from the designed one (sensor plus command, as the
                 estimator's innovation sees it: `LQGController.latency_error_s`, less 3σ) by
                 more than `latency_band_s` (design.delay_uncertainty_s, what the design
                 tolerates) + `latency_fault_margin_s`, or by more than
                 `latency_harm_limit_s` (safety.latency_error_limit_m over the profile's RMS
                 slope: on the command path a latency error δ costs ṙ·δ of tracking, and
                 the innovation cannot tell it from a sensor error): the feedback or the
                 schedule would act at the wrong time, so the loop refuses instead of
                 degrading silently.
- SPINDLE        angle-synchronous playback (an orbit schedule) without a spindle angle, with
                 no fresh one for more than safety.sensor_timeout_cycles (the encoder's frames
                 stopped), or with the spindle's speed outside 1 ± reference.rpm_band of
                 reference.rpm (`rtctl.runtime.angle_playback`; RUNNING only: a spindle that is
                 not turning yet may be ARMED, and START with it refuses at once).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from rtctl.config.schema import SafetyConfig
from rtctl.recording.record import LoopState

_CHECKED = frozenset((LoopState.ARMED, LoopState.RUNNING))   # states every check applies in
_NONE: tuple = ()


class Fault(enum.IntFlag):
    """Fault bits recorded in `fault_flags` and sent as the heartbeat's fault code."""
    SENSOR_TIMEOUT = 1 << 0
    AMP_HEARTBEAT = 1 << 1
    AMP_FAULT = 1 << 2
    ENVELOPE = 1 << 3
    NONFINITE = 1 << 4
    INNOVATION = 1 << 5
    OVERRUN_STREAK = 1 << 6
    RECORDER_LOST = 1 << 7
    TX_FAILED = 1 << 8
    AMP_TRACKING = 1 << 9
    LATENCY = 1 << 10
    SPINDLE = 1 << 11


class Request(enum.IntEnum):
    """Operator requests (Control frame, status socket, signals)."""
    NONE = 0
    ARM = 1
    START = 2
    STOP = 3
    CLEAR = 4


def fault_code(bits: int) -> int:
    """Heartbeat fault code: 1 + index of the lowest set fault bit, 0 for none."""
    return 0 if bits == 0 else (bits & -bits).bit_length()


@dataclass(slots=True)
class CycleInputs:
    """What the supervisor looks at each cycle (filled by the loop)."""
    t_ns: int = 0
    cycles_since_sensor: int = 1 << 30
    position_m: float = 0.0
    amp_age_ns: int = 1 << 62
    amp_faulted: bool = False
    overrun: bool = False
    missed: int = 0              # deadlines missed (skipped) just before this cycle
    innovation_m: float = 0.0
    nonfinite: bool = False      # the field computed this cycle (RUNNING) is not finite
    recorder_ok: bool = True
    schedule_done: bool = False
    tx_errors_in_row: int = 0    # sends refused by the bus in a row, up to the last cycle
    amp_fresh: bool = False      # an AmplifierStatus frame arrived this cycle
    amp_current_A: float = 0.0   # its measured current
    cmd_lo_A: float = 0.0        # band of the commands it can be following (see the module)
    cmd_hi_A: float = 0.0
    latency_error_s: float = 0.0  # confident latency-error estimate (0: none or unsure)
    spindle_ok: bool = True      # angle-synchronous: angle known and speed inside the band


@dataclass(frozen=True)
class Transition:
    t_ns: int
    from_state: LoopState
    to_state: LoopState
    cause: str
    cause_code: int


@dataclass(slots=True)
class Supervisor:
    """The state machine; holds only its state, latched faults, the overrun streak and the
    amplifier's tracking run (cycles since the first of an unbroken run of bad samples, −1
    when the newest sample was good). `latency_band_s`: the latency error the design
    tolerates (design.delay_uncertainty_s); `latency_harm_limit_s`: the latency error that
    costs safety.latency_error_limit_m of tracking on this schedule (inf: no limit)."""
    cfg: SafetyConfig
    fault_on_recorder_loss: bool = True
    latency_band_s: float = 0.0
    latency_harm_limit_s: float = math.inf
    state: LoopState = LoopState.IDLE
    faults: int = 0
    overrun_streak: int = 0
    pending: list = field(default_factory=list)
    amp_off_cycles: int = -1

    def request(self, req: Request) -> None:
        """Queue an operator request; handled at the next cycle."""
        self.pending.append(Request(req))

    def check(self, x: CycleInputs) -> int:
        """Fault bits raised by this cycle's inputs (for ARMED and RUNNING)."""
        c = self.cfg
        bits = 0
        if x.cycles_since_sensor > c.sensor_timeout_cycles:
            bits |= Fault.SENSOR_TIMEOUT
        if x.amp_age_ns > c.heartbeat_timeout_s * 1e9:
            bits |= Fault.AMP_HEARTBEAT
        if x.amp_faulted:
            bits |= Fault.AMP_FAULT
        if not (c.envelope_min_m <= x.position_m <= c.envelope_max_m):
            bits |= Fault.NONFINITE if not math.isfinite(x.position_m) else Fault.ENVELOPE
        if x.nonfinite:
            bits |= Fault.NONFINITE
        if abs(x.innovation_m) > c.innovation_limit_m:
            bits |= Fault.INNOVATION
        if self.overrun_streak > c.max_overrun_streak:
            bits |= Fault.OVERRUN_STREAK
        if self.fault_on_recorder_loss and not x.recorder_ok:
            bits |= Fault.RECORDER_LOST
        if x.tx_errors_in_row > c.max_tx_errors_in_row:
            bits |= Fault.TX_FAILED
        if x.amp_fresh and self.amp_off_cycles >= c.amp_tracking_cycles:
            bits |= Fault.AMP_TRACKING
        if abs(x.latency_error_s) > self.latency_limit_s:
            bits |= Fault.LATENCY
        if not x.spindle_ok:
            bits |= Fault.SPINDLE
        return bits

    @property
    def latency_limit_s(self) -> float:
        """Largest tolerated latency error (s): the design's band plus the fault margin, and
        never more than what costs safety.latency_error_limit_m of tracking."""
        return min(self.latency_band_s + self.cfg.latency_fault_margin_s,
                   self.latency_harm_limit_s)

    def amp_tracking_error(self, x: CycleInputs) -> bool:
        """This cycle's AmplifierStatus sample lies outside the command band ± tolerance."""
        tol = self.cfg.amp_tracking_tolerance_A
        i = x.amp_current_A
        return not (x.cmd_lo_A - tol <= i <= x.cmd_hi_A + tol)    # NaN: an error

    def _track_amplifier(self, x: CycleInputs) -> None:
        """Advance the tracking run by this cycle (and the deadlines missed before it)."""
        if self.state not in _CHECKED:
            self.amp_off_cycles = -1
            return
        if self.amp_off_cycles >= 0:
            self.amp_off_cycles += 1 + x.missed
        if x.amp_fresh:
            if not self.amp_tracking_error(x):
                self.amp_off_cycles = -1
            elif self.amp_off_cycles < 0:
                self.amp_off_cycles = 0

    def ready(self, x: CycleInputs) -> bool:
        """IDLE → ARMED: no cause of an ARMED fault is present (none would trip at once)."""
        c = self.cfg
        return (x.cycles_since_sensor <= c.sensor_timeout_cycles
                and x.amp_age_ns <= c.heartbeat_timeout_s * 1e9 and not x.amp_faulted
                and c.envelope_min_m <= x.position_m <= c.envelope_max_m
                and self.overrun_streak == 0
                and x.tx_errors_in_row <= c.max_tx_errors_in_row
                and (x.recorder_ok or not self.fault_on_recorder_loss))

    def step(self, x: CycleInputs) -> list[Transition]:
        """Advance one cycle: `requests` then `supervise`; returns the transitions taken."""
        out = self.requests(x)
        return [*out, *self.supervise(x)] if out else self.supervise(x)

    def requests(self, x: CycleInputs) -> tuple[Transition, ...]:
        """First part of a cycle: the operator requests queued since the last one (uses
        x.t_ns only). The loop calls it before it computes the field, so a start takes
        effect in the cycle that sees it."""
        if not self.pending:              # usually empty: no new list every cycle
            return _NONE
        out: list[Transition] = []
        requests, self.pending = self.pending, []
        for req in requests:
            self._handle_request(req, x, out)
        return tuple(out)

    def supervise(self, x: CycleInputs) -> list[Transition]:
        """Second part of a cycle: the checks, readiness and the end of the schedule.

        The overrun streak counts missed deadlines in a row: a late cycle that skipped m
        deadlines adds m (at least 1), an on-time cycle resets it. A stall of the loop for
        max_overrun_streak + 1 periods therefore faults, however it is split into wake-ups."""
        self.overrun_streak = self.overrun_streak + max(1, x.missed) if x.overrun else 0
        self._track_amplifier(x)
        out: list[Transition] = []
        if self.state in _CHECKED:
            bits = self.check(x)
            if bits:
                self.faults |= bits
                names = "|".join(f.name.lower() for f in Fault if f & bits)
                self._go(LoopState.FAULT, x.t_ns, names, bits, out)
        if self.state == LoopState.IDLE and self.ready(x):
            self._go(LoopState.ARMED, x.t_ns, "sensor and amplifier ready", 0, out)
        if self.state == LoopState.RUNNING and x.schedule_done:
            self._go(LoopState.DONE, x.t_ns, "schedule complete", 0, out)
        return out

    def _handle_request(self, req: Request, x: CycleInputs, out: list) -> None:
        s = self.state
        if req == Request.START and s == LoopState.ARMED:
            self._go(LoopState.RUNNING, x.t_ns, "start requested", 0, out)
        elif req == Request.STOP and s in (LoopState.RUNNING, LoopState.ARMED):
            self._go(LoopState.DONE, x.t_ns, "stop requested", 0, out)
        elif req == Request.CLEAR and s == LoopState.FAULT:
            self.faults = 0
            self._go(LoopState.IDLE, x.t_ns, "fault cleared", 0, out)
        elif req == Request.ARM and s == LoopState.DONE:
            self._go(LoopState.IDLE, x.t_ns, "re-arm requested", 0, out)

    def _go(self, to: LoopState, t_ns: int, cause: str, code: int, out: list) -> None:
        out.append(Transition(t_ns, self.state, to, cause, int(code)))
        self.state = to


def latency_fault_hint(error_s: float, sigma_s: float, designed_command_s: float,
                       designed_sensor_s: float, *, too_fast: bool = False) -> str:
    """What a user does about a LATENCY fault: the loop's estimate of how far its latency is
    from the design's (the innovation sees only sensor + command together), and where to
    declare it. A current loop of bandwidth f behind the amplifier acts as a command delay of
    about 1/(2π f) at the profile's frequencies (2 kHz: 80 µs; `rtctl sim --find-latency`
    finds 80.2 µs).

    too_fast: the schedule's intersample check is above safety.predicted_error_limit_m for
    the rate (`rtctl.design.intersample.limit_note`). The force between the samples then lags
    the design's as a latency would, and the estimate reads that lag (6000 rpm × 5 lobes at
    2 kHz: +11.6 µs; declared, the session ran DONE at 3.4 µm, at 4.5 kHz at 0.36 µm): the
    hint says the rate comes first."""
    if not math.isfinite(error_s):
        return ""
    total_us = (designed_command_s + designed_sensor_s + error_s) * 1e6
    sigma = f" ± {sigma_s * 1e6:.1f}" if math.isfinite(sigma_s) else ""
    text = (f"the loop measured its latency (sensor plus command) {error_s * 1e6:+.1f}{sigma} "
            f"us off the design's, about {total_us:.0f} us in all")
    if too_fast:
        return (text + ": this part is too fast for the rate (the warning about the error "
                "between the samples), and the force's lag between the samples reads as such "
                "a latency; a faster loop.rate_hz is the cure (declaring the latency in "
                "design.delay_s only lets the part run at the predicted error)")
    return (text + ": declare it in design.delay_s (command path, including an amplifier "
            "current loop: ~1/(2 pi bandwidth)) and design.sensor_delay_s, or let `rtctl sim "
            "--find-latency` find it")


def lookahead_note(cfg, emulated: bool = False) -> str:
    """What to say when the command frame's look-ahead covers a longer controller stall than
    the rest of the configuration lets it: the amplifier would play on through
    actuator.lookahead_cycles periods, but the loop faults `overrun_streak` after
    safety.max_overrun_streak missed deadlines in a row; and, `emulated` (`rtctl sim`), the
    emulated amplifier's command watchdog (plant_sim.watchdog_s, counted from the last command
    that arrived) cuts its output before its buffer ends (a 22-period stall at 2 kHz with the
    default 10 ms: the tip 10 µm off at the resume). "" when both reach as far."""
    n, streak = cfg.actuator.lookahead_cycles, cfg.safety.max_overrun_streak
    reach_s = n / cfg.loop.rate_hz
    short = []
    if streak < n:
        short.append(f"safety.max_overrun_streak = {streak} faults after {streak} missed "
                     f"deadlines (set it to {n})")
    if emulated and cfg.plant_sim.watchdog_s <= reach_s:
        short.append(f"the emulated amplifier's watchdog (plant_sim.watchdog_s = "
                     f"{cfg.plant_sim.watchdog_s:g} s) cuts its output before its buffer ends "
                     f"(set it above {reach_s:g} s)")
    if not short:
        return ""
    return (f"actuator.lookahead_cycles = {n} lets the amplifier play through a controller "
            f"stall of {n} periods ({reach_s * 1e3:g} ms), but " + "; and ".join(short))
