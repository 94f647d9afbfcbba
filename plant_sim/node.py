"""The emulator's CAN node: amplifier and position sensor on a python-can bus.

A thin layer over the pure `TruthPlant`. The caller owns time (one clock, absolute
deadlines; the node never reads a clock itself) and calls, per control
cycle k at t_k = t0 + k·Δt (Δt = `Emulator.period_ns`):

    emu.publish(t_k)            # TipPosition measured at t_k; AmplifierStatus at
                                # plant_sim.status_rate_hz and on any state/fault change
    ... the controller reads, computes and sends one CurrentCommand ...
    emu.consume(t_k)            # read every pending frame; the newest CurrentCommand wins
    emu.advance(t_k, Δt)        # physics over [t_k, t_{k+1}]: with the linear hold the
                                # current ramps from the previous setpoint to the newest one,
                                # which is reached at t_{k+1}

Under a simulated clock on python-can's `virtual` bus this is the lockstep mode
(deterministic, faster than real time); `plant_sim.server` calls the same three methods from
its own fixed-rate loop. Frames are encoded by pre-bound `rtctl.protocol.FrameEncoder`s (the
builders' bytes, without their per-call lookups) and the received ones checked by
`FrameDecoder.check` (rejections are counted in `decoder.counts`); the bus is polled without
python-can's generic `recv` wrapper where that is equivalent (`rtctl.protocol.nonblocking_poll`).
Without injected faults a cycle takes the lean path: no fault-mask evaluation, no `Frame`
objects.

Sensor (at publish): position = tip(t_k − L) − ρ cos(θ(t_k − L) + φ0) + noise, L =
plant_sim.sensor_latency_s (plant_sim.sensor_noise_m RMS, seeded by plant_sim.seed) quantized
to 1 nm; the tip between substep nodes is interpolated linearly. ρ cos(θ + φ0) is the part's
runout (plant_sim.spindle_runout_m; `plant_sim.spindle`): the sensor measures the tool against
the spindle's running-out axis, so a learner can see it. The frame is stamped with the
sampling instant t_k (FD `sample_time_us`; free-running `sample_tag` = t_k in µs mod 2^16).
Faults act here (see `plant_sim.faults`).

Spindle (`plant_sim.spindle`): its encoder is latched at t_k, the sample's instant. On CAN FD
the count and the revolution (mod 256) ride in TipPosition_FD; on classic CAN a SpindleAngle
frame follows each TipPosition (same sample_tag's low byte, revolution mod 16) when
reference.sync = "angle" (`sends_angle_frame`). `advance` steps the spindle with the plant
(the wander's draws from a stream of their own) and hands its samples to the truth log. With
the ideal spindle (no speed error, wander, ramp or step) and no truth log there is nothing to
step: θ = ω0 (t − t0) is read in closed form.

Sync mode (can.sync = true; docs/protocol.md): the node is event-driven. `consume` reads the
bus; a Sync frame at t_k latches the command received since the previous SYNC as the one the
amplifier applies over [t_k, t_{k+1}] (so the command received after SYNC k is applied at
SYNC k+1) and publishes the sample taken on it (`sample_tag` = the SYNC's counter). The caller
calls `consume(t_k)` then `advance(t_k, Δt)` and never `publish`. A period without a SYNC (the
controller stalled) is a flywheel period: no sample, and the amplifier plays its look-ahead.
A command is placed by the SYNC it answers (the last one before it on the bus: the controller
sends its SYNC, then its command): due at the next SYNC's period, and one that arrives after
that period was flywheeled (a controller that lost the CPU between its check and its send)
plays from the setpoint of the present period, not from its first (`late_commands`; applied
from its first, it put the plant two periods back on the part: 15 µm off, FAULT latency).

Look-ahead (actuator.lookahead_cycles): each CurrentCommand carries the next setpoints; a
period for which no new command arrived plays the next of them, up to lookahead_cycles in a
row, then holds the last. AmplifierStatus reports it (`lookahead_active`, `lookahead_played`).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field

import can
import numpy as np

from plant_sim.amplifier import FAULT_BITS
from plant_sim.faults import (
    BUS_FLOOD_FRAMES_PER_PERIOD,
    COUNTER_JUMP_STEP,
    NOISE_BURST_RMS_M,
    SENSOR_DELAY_PERIODS,
    FaultSchedule,
)
from plant_sim.physics.cutting import SpindleAtPeriod
from plant_sim.plant import AmpCommand, PlantState, TruthPlant
from plant_sim.spindle import (
    RUNOUT_PHASE_RAD,
    Spindle,
    SpindleReading,
    spindle_params,
    spindle_seed_sequence,
)
from plant_sim.truth_factory import make_truth
from plant_sim.truth_writer import TruthRingSink
from plant_sim.truthlog import TruthLog
from rtctl.config import Config
from rtctl.protocol import (
    AmplifierMode,
    FrameDecoder,
    FrameEncoder,
    MessageKind,
    current_uA_from_A,
    frame_sender,
    ids_from_can_config,
    load_protocol,
    lookahead_currents_A,
    nonblocking_poll,
    quantize_position_nm,
    time_us_from_ns,
    to_can_message,
)
from rtctl.protocol.frames import Frame

_B = FAULT_BITS
_SENSOR_FRAME_FAULTS = (_B["sensor_stop"] | _B["sensor_garbage"] | _B["bad_crc"]
                        | _B["counter_jump"] | _B["sensor_delay"])


_CURRENT_COMMAND = int(MessageKind.CURRENT_COMMAND)
_CONTROL = int(MessageKind.CONTROL)
_SYNC = int(MessageKind.SYNC)
_MODE_OFF = int(AmplifierMode.OFF)


def sends_angle_frame(cfg: Config) -> bool:
    """A classic bus carries the SpindleAngle frame when the controller plays the schedule by
    the angle (reference.sync = "angle"); FD carries the angle in TipPosition_FD always."""
    return not cfg.can.fd and bool(getattr(cfg.reference, "by_angle", False))


def protocol_from_config(cfg: Config):
    """The rtctl protocol at the configured IDs, classic or FD (can.fd)."""
    return load_protocol(ids_from_can_config(cfg.can), fd=cfg.can.fd)


@dataclass
class EmulatorStats:
    """Counters of the node (mutable; read them, do not reset them)."""
    cycles: int = 0
    tip_frames_sent: int = 0
    angle_frames_sent: int = 0
    status_frames_sent: int = 0
    fault_frames_sent: int = 0
    commands: int = 0
    commands_superseded: int = 0
    control_frames: int = 0
    other_frames: int = 0
    syncs: int = 0
    flywheel_periods: int = 0         # sync mode: periods without a SYNC
    lookahead_periods: int = 0        # periods played from the look-ahead buffer
    late_commands: int = 0            # sync mode: applied after their period, placed by SYNC
    held_periods: int = 0             # periods with neither a new command nor look-ahead left
    sent: dict = field(default_factory=dict)


class Emulator:
    """Amplifier + sensor node over a `TruthPlant`; bus and clock come from the caller."""

    def __init__(self, cfg: Config, bus: can.BusABC, *, t0_ns: int = 0,
                 truth_log: TruthLog | TruthRingSink | None = None,
                 plant: TruthPlant | None = None) -> None:
        self.cfg = cfg
        self.bus = bus
        self.plant = plant or make_truth(cfg)
        self.period_ns = self.plant.period_ns
        self.protocol = protocol_from_config(cfg)
        self.decoder = FrameDecoder(self.protocol, cfg.can.max_counter_delta)
        self.faults = FaultSchedule(cfg.plant_sim.faults)
        self.truth_log = truth_log
        self.stats = EmulatorStats()
        self.t0_ns = int(t0_ns)
        self.state: PlantState = self.plant.rest_state(self.t0_ns)
        self._pending: AmpCommand | None = None
        self._pending_la: tuple[float, ...] = ()
        self._latched_la: tuple[float, ...] = ()
        ps = cfg.plant_sim
        noise_seq, fault_seq = np.random.SeedSequence(ps.seed).spawn(2)
        self._noise_rng = np.random.default_rng(noise_seq)
        self._fault_rng = np.random.default_rng(fault_seq)
        self._noise = np.empty(0)
        self._noise_i = 0
        self._noise_m = ps.sensor_noise_m
        self._fd = cfg.can.fd
        m = self.plant.substeps
        self._h_ns = self.period_ns / m
        self._lat_sub = ps.sensor_latency_s * 1e9 / self._h_ns
        periods = 1 << max(1, int(np.ceil(np.log2(self._lat_sub / m + 3))))
        self._hist = np.zeros(periods * m)     # tip at global substep index g (mod size)
        self._g = 0                            # global substep index of state.t_ns
        self._no_lag = self._lat_sub == 0.0    # the sensor reads the tip at t: no history
        self._tip_now = 0.0                    # true tip at state.t_ns (m)
        self._tip_index = self.plant.rod.model.elements - 1
        self._tip_counter = 0
        self._status_counter = 0
        self._status_every = max(1, int(round(1e9 / (cfg.plant_sim.status_rate_hz
                                                     * self.period_ns))))
        self._status_sent: tuple[int, int] | None = None     # (state, code) last sent
        self._status_cycle = -(1 << 30)                      # cycle it was last sent in
        self._stuck_nm: int | None = None
        self._stuck_encoder: tuple[int, int] | None = None   # encoder_stop: frozen counts
        self._delayed: list[tuple[int, Frame]] = []   # (due cycle, frame)
        self._cycle = 0
        self._flood_ids = np.array(sorted(set(range(0x800)) - set(self.protocol.by_id)))
        self._tip_enc = FrameEncoder(self.protocol, MessageKind.TIP_POSITION)
        self._status_enc = FrameEncoder(self.protocol, MessageKind.AMPLIFIER_STATUS)
        self._has_faults = bool(self.faults.windows)
        self.spindle = Spindle(spindle_params(cfg, self.faults.spindle_steps), self.period_ns,
                               self.plant.node_offsets_ns, self.t0_ns)
        self._spindle_rng = np.random.default_rng(spindle_seed_sequence(ps.seed))
        self.spindle_state = self.spindle.initial(self._spindle_rng)
        # the ideal spindle is a closed form of time: no state to step (its truth log gets
        # `ideal_period`); any other is stepped every period
        self._spindle_steps = not self.spindle.ideal
        # a truth sink takes the spindle's period if its append has a `spindle` parameter
        # (TruthLog, TruthRingSink; a test's stand-in with the older four need not)
        self._log_spindle = (truth_log is not None
                             and "spindle" in inspect.signature(truth_log.append).parameters)
        self._ideal_log = self.spindle.ideal and self._log_spindle
        self._wander_z = np.empty(0)
        self._wander_i = 0
        self._runout = self.spindle.runout_m != 0.0
        self._latency_s = ps.sensor_latency_s
        self._angle_enc = (FrameEncoder(self.protocol, MessageKind.SPINDLE_ANGLE)
                           if sends_angle_frame(cfg) else None)
        self._angle_counter = 0
        # the cut's "one revolution earlier" and depth follow the true spindle (independent
        # truth with a cut, the spindle not ideal or running out; plant_sim.physics.cutting)
        machine = getattr(self.plant, "machine", None)
        self._cut_follows_spindle = bool(
            machine is not None and machine.cutting is not None
            and (not self.spindle.ideal or self.spindle.runout_m != 0.0))
        self._poll = nonblocking_poll(bus)
        # the frames of every period, by their payloads (python-can's blocking send)
        self._send_tip = frame_sender(bus, self._tip_enc, None)
        self._send_status = frame_sender(bus, self._status_enc, None)
        self._send_angle_frame = (None if self._angle_enc is None
                                  else frame_sender(bus, self._angle_enc, None))
        self.sync = bool(cfg.can.sync)
        self.lookahead_cycles = int(cfg.actuator.lookahead_cycles)
        self._latched: AmpCommand | None = None     # sync mode: latched at the last SYNC
        # sync mode: the period of the last SYNC, and the period each command is due (the one
        # after the SYNC it answers)
        self._sync_cycle = 0
        self._pending_due = self._latched_due = 0
        self._sync_seen = False                      # a SYNC arrived in this period
        self._sync_tag = 0
        self._buffer: tuple[float, ...] = ()         # look-ahead of the last command (A)
        self._buffer_cmd: AmpCommand | None = None
        self._played = 0                             # look-ahead periods played in a row
        self._la_active = False
        self._la_count = 0                           # periods played, ever (mod 256 on wire)

    # ----------------------------------------------------------------- sensor
    def _tip_at_latency(self) -> float:
        """True tip at t − sensor latency, linear between substep nodes (rest before t0)."""
        if self._no_lag:
            return self._tip_now
        f = self._g - self._lat_sub
        if f < 0.0:
            return 0.0
        hist, size = self._hist, self._hist.size
        i = int(f)
        w = f - i
        y0 = float(hist[i % size])
        return y0 if w == 0.0 else y0 + w * (float(hist[(i + 1) % size]) - y0)

    def _draw_noise(self) -> float:
        if self._noise_i >= self._noise.size:
            self._noise = self._noise_rng.standard_normal(4096)
            self._noise_i = 0
        z = float(self._noise[self._noise_i])
        self._noise_i += 1
        return z

    def spindle_reading(self) -> SpindleReading:
        """The spindle at the node's time (state.t_ns): what the encoder latches there."""
        return self.spindle.reading(self.spindle_state, self.state.t_ns)

    def measure_nm(self, mask: int) -> tuple[int, bool]:
        """One sensor reading (nm, saturated) with runout, noise, latency and quantization."""
        y = self._tip_at_latency()
        if self._runout:
            y -= self.spindle.runout_at(self.spindle_state, self.state.t_ns, self._latency_s)
        sigma = self._noise_m
        if mask & _B["noise_burst"]:
            sigma = float(np.hypot(sigma, NOISE_BURST_RMS_M))
        if sigma > 0.0:
            y += sigma * self._draw_noise()
        return quantize_position_nm(y)

    # ----------------------------------------------------------------- publish
    def publish(self, t_ns: int) -> None:
        """Send the frames of cycle t_ns: TipPosition every cycle, AmplifierStatus every
        `status_rate_hz` period and at once when its state or fault code changes (the
        protocol's 100 Hz heartbeat, docs/protocol.md), and injected faults."""
        if t_ns != self.state.t_ns:
            self._check_time(t_ns)
        mask = self.faults.active_mask(t_ns) if self._has_faults else 0
        stats = self.stats
        stats.cycles += 1
        if mask & _SENSOR_FRAME_FAULTS or self._delayed:
            self._publish_faulty_tip(t_ns, mask)
        else:
            self._send_tip(self._tip_payload(t_ns, mask, 1))
            stats.tip_frames_sent += 1
        if self._angle_enc is not None and not mask & (_B["sensor_stop"] | _B["encoder_stop"]):
            self._send_angle(t_ns)
        if not mask & _B["amp_heartbeat_loss"]:
            state = self.state
            amp_state, code = self.plant.amplifier_status(state, t_ns, mask)
            report = (int(amp_state), code)
            # free-running: every status period; sync mode, where flywheel periods publish
            # nothing: at the first SYNC a status period after the last one
            due = (self._cycle - self._status_cycle >= self._status_every if self.sync
                   else self._cycle % self._status_every == 0)
            if due or report != self._status_sent:
                self._status_sent = report
                self._status_cycle = self._cycle
                self._status_counter = counter = (self._status_counter + 1) & 0xF
                self._send_status(self._status_enc.payload(
                    (counter, report[0], current_uA_from_A(state.current_A), code,
                     int(self._la_active), self._la_count & 0xFF)))
                stats.status_frames_sent += 1
        if mask & _B["bus_flood"]:
            self._flood()

    def _tip_payload(self, t_ns: int, mask: int, counter_step: int) -> bytes:
        """TipPosition payload of cycle t_ns (advances the sensor's rolling counter)."""
        if mask & _B["sensor_stuck"]:
            if self._stuck_nm is None:
                self._stuck_nm = self.measure_nm(mask)
            position_nm, saturated = self._stuck_nm
        else:
            self._stuck_nm = None
            position_nm, saturated = self.measure_nm(mask)
        self._tip_counter = counter = (self._tip_counter + counter_step) & 0xF
        sample_us = time_us_from_ns(t_ns)            # the sampling instant
        tag = self._sync_tag if self.sync else sample_us & 0xFFFF
        if self._fd:
            count, revolution = self.spindle.encoder_at(self.spindle_state, self.state.t_ns)
            if mask & _B["encoder_stop"]:            # the counts freeze, the spindle turns on
                if self._stuck_encoder is None:
                    self._stuck_encoder = (count, revolution)
                count, revolution = self._stuck_encoder
            else:
                self._stuck_encoder = None
            return self._tip_enc.payload((counter, 1, int(saturated), 0, position_nm, tag,
                                          sample_us, count, revolution))
        return self._tip_enc.payload((counter, 1, int(saturated), 0, position_nm, tag))

    def _send_angle(self, t_ns: int) -> None:
        """The classic SpindleAngle frame of the sample at t_ns (encoder latched at t_ns)."""
        count, revolution = self.spindle.encoder_at(self.spindle_state, self.state.t_ns)
        tag = self._sync_tag if self.sync else time_us_from_ns(t_ns) & 0xFFFF
        self._angle_counter = counter = (self._angle_counter + 1) & 0xF
        self._send_angle_frame(self._angle_enc.payload(
            (counter, revolution % 16, count, tag & 0xFF)))
        self.stats.angle_frames_sent += 1

    def _tip_frame(self, t_ns: int, mask: int, counter_step: int) -> Frame:
        enc = self._tip_enc
        return Frame(enc.arbitration_id, self._tip_payload(t_ns, mask, counter_step), enc.is_fd)

    def _publish_faulty_tip(self, t_ns: int, mask: int) -> None:
        send = self._send
        k = self._cycle
        if mask & _B["sensor_stop"]:
            frame = None
        elif mask & _B["sensor_garbage"]:
            frame = self._garbage_frame()
        else:
            step = COUNTER_JUMP_STEP if mask & _B["counter_jump"] else 1
            frame = self._tip_frame(t_ns, mask, step)
            if mask & _B["bad_crc"]:
                frame = frame._replace(data=bytes([frame.data[0] ^ 0xA5]) + frame.data[1:])
        if frame is not None and mask & _B["sensor_delay"]:
            self._delayed.append((k + SENSOR_DELAY_PERIODS, frame))
            frame = None
        flush_all = not mask & _B["sensor_delay"]
        while self._delayed and (flush_all or self._delayed[0][0] <= k):
            send(self._delayed.pop(0)[1])
            self.stats.tip_frames_sent += 1
        if frame is not None:
            send(frame)
            if mask & (_B["sensor_garbage"] | _B["bad_crc"]):
                self.stats.fault_frames_sent += 1
            else:
                self.stats.tip_frames_sent += 1

    def _garbage_frame(self) -> Frame:
        """Random payload of random length on the TipPosition ID, never a valid frame."""
        spec = self.protocol.specs[1]
        rng = self._fault_rng
        lengths = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12) if self._fd else tuple(range(9))
        n = int(rng.choice(lengths))
        data = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        if n == spec.length_bytes:
            reg = spec.crc_seed
            for byte in data[1:]:
                reg = self.protocol.crc_table[reg ^ byte]
            if reg ^ self.protocol.crc_params.xorout == data[0]:
                data[0] ^= 0xFF
        return Frame(spec.arbitration_id, bytes(data), self._fd and n > 8)

    def _flood(self) -> None:
        rng = self._fault_rng
        ids = rng.choice(self._flood_ids, BUS_FLOOD_FRAMES_PER_PERIOD)
        payload = rng.integers(0, 256, (BUS_FLOOD_FRAMES_PER_PERIOD, 8), dtype=np.uint8)
        for arb, data in zip(ids.tolist(), payload, strict=True):
            self._send(Frame(arb, data.tobytes(), False))
            self.stats.fault_frames_sent += 1

    def _send(self, frame: Frame) -> None:
        self.bus.send(to_can_message(frame))

    # ----------------------------------------------------------------- consume
    def consume(self, t_ns: int) -> int:
        """Read every pending frame; returns how many were read.

        A valid CurrentCommand becomes the amplifier's newest command, stamped t_ns (the
        watchdog counts from it); enable = enable bit and mode ≠ OFF. Control and other
        frames are counted and ignored; invalid frames are counted by `decoder`."""
        poll, receive = self._poll, self.receive
        n = 0
        while (msg := poll()) is not None:
            n += 1
            receive(msg, t_ns)
        return n

    def receive(self, msg: can.Message, t_ns: int, sample: bool = True) -> None:
        """Handle one received frame at node time t_ns (what `consume` does for each; the
        event-driven sync-mode server calls it for the frame it waited for). `sample` False:
        a SYNC latches the command but takes no sample (it came after its period)."""
        checked = self.decoder.check(msg)
        if checked is None:
            return
        stats = self.stats
        kind, raws, _lost = checked
        if kind == _CURRENT_COMMAND:      # raws: crc, counter, enable, mode, current_uA…
            if self._pending is not None:
                stats.commands_superseded += 1
            self._pending = AmpCommand(raws[4] / 1e6, raws[2] == 1 and raws[3] != _MODE_OFF,
                                       int(t_ns))
            self._pending_la = lookahead_currents_A(raws[4], raws[5], raws[6:])
            self._pending_due = self._sync_cycle + 1
            stats.commands += 1
        elif kind == _SYNC and self.sync:
            self._on_sync(t_ns, raws[2], sample)
        elif kind == _CONTROL:
            stats.control_frames += 1
        else:
            stats.other_frames += 1

    def unsync(self, ahead: int = 1) -> None:
        """Sync mode: the SYNC just received belongs to a period already advanced without it,
        `ahead` periods back (`plant_sim.server.serve_sync`): keep the command it latched
        for the next period, and wait for the next SYNC to advance."""
        self._sync_seen = False
        self._sync_cycle = self._cycle - ahead

    @property
    def synced(self) -> bool:
        """Sync mode: a SYNC arrived in the current period (its sample is out, the command
        latched): the period can be advanced at once."""
        return self._sync_seen

    def _on_sync(self, t_ns: int, sync_counter: int, sample: bool = True) -> None:
        """SYNC at t_ns: latch the command received since the last SYNC, sample, publish
        (`sample` False: latch only)."""
        self.stats.syncs += 1
        if self._sync_seen:                 # a second SYNC in one period: sample only
            self._sync_tag = sync_counter
            return
        self._sync_seen = True
        self._latched, self._latched_la = self._pending, self._pending_la
        self._latched_due = self._pending_due
        self._pending, self._pending_la = None, ()
        self._sync_tag = sync_counter
        self._sync_cycle = self._cycle
        if sample:
            self.publish(t_ns)

    def _period_command(self) -> AmpCommand | None:
        """The command of the coming period: a new one if one arrived for it (free-running:
        since the last period; sync mode: latched at this period's SYNC, or, without a SYNC,
        whatever arrived), else the next look-ahead setpoint (up to lookahead_cycles in a
        row), else None (the plant holds the last)."""
        if self.sync:
            if self._sync_seen:
                new, la, due = self._latched, self._latched_la, self._latched_due
                self._latched, self._latched_la = None, ()
            else:                   # a flywheel: the newest command there is
                self.stats.flywheel_periods += 1
                if self._pending is not None:
                    new, la, due = self._pending, self._pending_la, self._pending_due
                    self._pending, self._pending_la = None, ()
                else:               # latched by a SYNC that came after its period
                    new, la, due = self._latched, self._latched_la, self._latched_due
                    self._latched, self._latched_la = None, ()
            self._sync_seen = False
            if new is not None and self._cycle > due:
                held = self._place_late(new, la, self._cycle - due)
                if held is not None:
                    return held
                new = None            # placed: the look-ahead below plays this period's
        else:
            new, la = self._pending, self._pending_la
            self._pending, self._pending_la = None, ()
        if new is not None:
            self._buffer, self._buffer_cmd, self._played = la, new, 0
            self._la_active = False
            return new
        base = self._buffer_cmd
        if base is not None and self._played < min(len(self._buffer), self.lookahead_cycles):
            current_A = self._buffer[self._played]
            self._played += 1
            self._la_active = True
            self._la_count += 1
            self.stats.lookahead_periods += 1
            return AmpCommand(current_A, base.enable, base.t_ns)
        self._la_active = False
        self.stats.held_periods += base is not None
        return None

    def _place_late(self, new: AmpCommand, la: tuple[float, ...],
                    late: int) -> AmpCommand | None:
        """Sync mode: a command `late` periods after the one it was due in. Its own setpoint
        and la[0 … late − 2] belong to periods already played: it becomes the buffer with
        those marked played, so this period plays la[late − 1] as any look-ahead period
        (None); with all of them past, the newest one holds (its command)."""
        self.stats.late_commands += 1
        n = min(len(la), self.lookahead_cycles)
        self._buffer, self._buffer_cmd = la, new
        if late > n:
            self._played = n
            self._la_active = False
            return AmpCommand(la[n - 1] if n else new.current_A, new.enable, new.t_ns)
        self._played = late - 1
        return None

    # ----------------------------------------------------------------- advance
    def advance(self, t_ns: int, period_ns: int) -> None:
        """Integrate the plant over [t_ns, t_ns + period_ns] with the period's command."""
        if t_ns != self.state.t_ns:
            self._check_time(t_ns)
        if period_ns != self.period_ns:
            raise ValueError(f"advance by {period_ns} ns: this emulator steps exactly one "
                             f"control period of {self.period_ns} ns")
        mask = self.faults.active_mask(t_ns) if self._has_faults else 0
        if self._cut_follows_spindle:
            self._spindle_to_cut()
        self.state, samples = self.plant.step(self.state, self._period_command(), t_ns, mask)
        m = self.plant.substeps
        if self._no_lag:
            self._tip_now = float(self.state.x[self._tip_index])
        else:
            hist = self._hist
            i = self._g % hist.size             # a multiple of m: the period fits
            hist[i:i + m] = samples.tip_m
            hist[(i + m) % hist.size] = self.state.x[self._tip_index]
        self._g += m
        spindle = None
        if self._ideal_log:
            spindle = self.spindle.ideal_period(t_ns)
        elif self._spindle_steps:
            self.spindle_state, spindle = self.spindle.period(self.spindle_state,
                                                              self._draw_wander())
        if self._log_spindle:
            self.truth_log.append(self._cycle, t_ns, samples, mask, spindle)
        elif self.truth_log is not None:
            self.truth_log.append(self._cycle, t_ns, samples, mask)
        self._cycle += 1

    def _spindle_to_cut(self) -> None:
        """Hand the spindle at the period start to the cut (the plant's machine state)."""
        _, frac, speed = self.spindle.revolutions_at(self.spindle_state, self.state.t_ns)
        ms = self.state.machine
        spindle = SpindleAtPeriod(2.0 * np.pi * frac, speed, self.spindle.runout_m,
                                  RUNOUT_PHASE_RAD)
        self.state = self.state._replace(machine=ms._replace(spindle=spindle))

    def _draw_wander(self) -> float:
        """The next standard normal draw of the spindle's wander (its own stream)."""
        if not self.spindle.params.wander:
            return 0.0
        if self._wander_i >= self._wander_z.size:
            self._wander_z = self._spindle_rng.standard_normal(4096)
            self._wander_i = 0
        z = float(self._wander_z[self._wander_i])
        self._wander_i += 1
        return z

    def _check_time(self, t_ns: int) -> None:
        if t_ns != self.state.t_ns:
            raise ValueError(f"t_ns = {t_ns}: the emulator is at {self.state.t_ns} ns "
                             f"(publish/consume/advance go in order, one period at a time)")

    @property
    def cycle(self) -> int:
        """Index k of the current control cycle."""
        return self._cycle

    def close(self) -> None:
        """Finish the truth log (the bus belongs to the caller)."""
        if self.truth_log is not None:
            self.truth_log.close()
