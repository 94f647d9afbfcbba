"""Load-time checks across keys and against the CAN protocol (the DBC).

A value that passes its own key's range can still be impossible together with others, or
impossible on the wire: a current limit the CurrentCommand frame cannot carry, an envelope
beyond what the TipPosition frame can report, a loop rate the bus cannot carry, two messages
at one arbitration ID. Each is refused here, at load, as a `ConfigError` naming the key, the
value and the allowed range -- instead of raising later inside the loop or the emulator.

The protocol bounds are read from the packaged `rtctl.dbc` on every call (cantools, ~20 ms),
so they cannot drift from the file the codec uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cantools.database.can import Database

from rtctl.config.errors import ConfigError
from rtctl.config.schema import Config
from rtctl.protocol.busload import SYNC_LENGTH_BYTES, bus_load, configured_case, frame_time_s
from rtctl.protocol.spec import FD_VARIANTS, LOOKAHEAD_CAPACITY, ids_from_can_config, load_dbc


@dataclass(frozen=True)
class WireBound:
    """Physical range [lo_si, hi_si] a configuration key must fit, from DBC signals."""

    key: str
    lo_si: float
    hi_si: float
    source: str        # "CurrentCommand.current_uA, CurrentCommand_FD.current_uA"
    symmetric: bool    # the key is a magnitude: both +value and -value must fit


#: Configuration key -> (logical message, signal, SI units per raw unit, symmetric).
#: The classic and the CAN FD variant of the message must both carry the value.
WIRE_KEYS: dict[str, tuple[str, str, float, bool]] = {
    "actuator.current_limit_A": ("CurrentCommand", "current_uA", 1e-6, True),
    "safety.envelope_min_m": ("TipPosition", "position_nm", 1e-9, False),
    "safety.envelope_max_m": ("TipPosition", "position_nm", 1e-9, False),
}


def wire_bounds(db: Database | None = None) -> dict[str, WireBound]:
    """The range each WIRE_KEYS key must fit, intersected over both message variants.

    db: the parsed DBC (default: the packaged rtctl.dbc, parsed now)."""
    db = load_dbc() if db is None else db
    out = {}
    for key, (kind, signal, scale, symmetric) in WIRE_KEYS.items():
        names = (kind, FD_VARIANTS[kind]) if kind in FD_VARIANTS else (kind,)
        sigs = [db.get_message_by_name(n).get_signal_by_name(signal) for n in names]
        lo = max(s.minimum for s in sigs) * scale
        hi = min(s.maximum for s in sigs) * scale
        if symmetric:
            lo, hi = -min(-lo, hi), min(-lo, hi)
        out[key] = WireBound(key, lo, hi, ", ".join(f"{n}.{signal}" for n in names), symmetric)
    return out


def _value(cfg: Config, key: str):
    section, name = key.split(".")
    return getattr(getattr(cfg, section), name)


def check_wire(cfg: Config) -> None:
    """Values that are encoded into frames fit their DBC signals; the IDs and the bus load."""
    db = load_dbc()
    for key, b in wire_bounds(db).items():
        v = _value(cfg, key)
        if not b.lo_si <= (abs(v) if b.symmetric else v) <= b.hi_si:
            rng = f"|value| <= {b.hi_si:g}" if b.symmetric else f"{b.lo_si:g} .. {b.hi_si:g}"
            raise ConfigError(f"{key} = {v!r}: outside what the protocol can carry ({rng}, "
                              f"from the DBC signal {b.source}); choose a value in that range")
    try:
        ids_from_can_config(cfg.can)
    except ValueError as e:
        raise ConfigError(f"can.*_id: {e}; give each message its own 11-bit ID") from None
    check_bus_load(cfg, db)
    check_sync_design(cfg)


#: python-can interfaces that carry frames without a CAN wire (in-process, UDP, a websocket):
#: a frame's arrival does not wait for its bits, so its wire time is 0 for ages and latencies.
NO_WIRE_INTERFACES = ("virtual", "udp_multicast", "remote")


def wire_time_s(c, length_bytes: int, is_fd: bool) -> float:
    """Worst-case wire time (s) of a frame on the configured bus; 0 where frames travel
    without a CAN wire (NO_WIRE_INTERFACES)."""
    if c.interface in NO_WIRE_INTERFACES:
        return 0.0
    data = c.data_bitrate if is_fd else c.bitrate
    return frame_time_s(length_bytes, is_fd, float(c.bitrate), float(data))


#: The design's latencies sync mode fixes (`sync_design_latencies`).
SYNC_DESIGN_KEYS = ("design.delay_s", "design.sensor_delay_s")


def sync_design_latencies(cfg: Config) -> dict[str, float]:
    """What sync mode fixes the design's latencies at (s; docs/protocol.md, Sync mode): the
    command lands one period later, the sample is one period old less the Sync frame's wire
    time, plus can.sensor_conversion_s. Keys `SYNC_DESIGN_KEYS`; for cfg's rate and bus,
    whether can.sync is on or not."""
    c = cfg.can
    period_s = 1.0 / cfg.loop.rate_hz
    wire_s = wire_time_s(c, SYNC_LENGTH_BYTES, c.fd)
    return {"design.delay_s": period_s,
            "design.sensor_delay_s": period_s - wire_s + c.sensor_conversion_s}


def check_sync_design(cfg: Config) -> None:
    """Sync mode fixes the latencies (`sync_design_latencies`; the loader sets the ones a
    configuration does not give). A design more than half a period off either would run on
    samples the loop must discard as stale: refused, naming the values to set."""
    if not cfg.can.sync:
        return
    period_s = 1.0 / cfg.loop.rate_hz
    want = sync_design_latencies(cfg)
    for key, value in want.items():
        have = _value(cfg, key)
        if abs(have - value) > 0.5 * period_s:
            raise ConfigError(f"{key} = {have!r}: can.sync = true fixes it at {value:.6g} s "
                              f"(docs/protocol.md, Sync mode); set design.delay_s = "
                              f"{want['design.delay_s']:.6g} and design.sensor_delay_s = "
                              f"{want['design.sensor_delay_s']:.6g} (or leave both unset: "
                              f"sync mode sets them), or can.sync = false")


def check_bus_load(cfg: Config, db: Database) -> None:
    """Two data frames per cycle plus the heartbeats must fit on the bus (load <= 1); on FD
    the CurrentCommand counts at the length its actuator.lookahead_cycles setpoints need."""
    c = cfg.can
    angle = not c.fd and cfg.reference.by_angle    # the classic SpindleAngle frame
    most = LOOKAHEAD_CAPACITY[c.fd]     # look-ahead setpoints a CurrentCommand carries
    fd_most = LOOKAHEAD_CAPACITY[True]
    if cfg.actuator.lookahead_cycles > most:
        raise ConfigError(f"actuator.lookahead_cycles = {cfg.actuator.lookahead_cycles}: a "
                          f"{'CAN FD' if c.fd else 'classic'} CurrentCommand carries at most "
                          f"{most} look-ahead setpoint(s); set it <= {most}"
                          f"{'' if c.fd else f' or can.fd = true (up to {fd_most})'}")
    case = configured_case("configured", cfg.loop.rate_hz, c.fd,
                           int(cfg.actuator.lookahead_cycles), float(c.bitrate),
                           float(c.data_bitrate if c.fd else c.bitrate), sync=c.sync,
                           spindle_angle=angle)
    length = case.command_length_bytes or case.data_length_bytes
    load = bus_load(case)
    if load > 1.0:
        per_frame = "CAN FD" if c.fd else "classic CAN"
        hint = ("lower loop.rate_hz or actuator.lookahead_cycles (the command frame's length "
                "follows it), or raise can.data_bitrate" if c.fd
                else "lower loop.rate_hz, raise can.bitrate or set can.fd = true")
        raise ConfigError(f"loop.rate_hz = {cfg.loop.rate_hz!r}: two {per_frame} frames "
                          f"{'and a Sync ' if c.sync else ''}"
                          f"{'and a SpindleAngle ' if angle else ''}"
                          f"({length} B) per cycle at can.bitrate = {c.bitrate}"
                          f"{f', can.data_bitrate = {c.data_bitrate}' if c.fd else ''} need "
                          f"{load:.0%} of the bus (the worst case must stay <= 100%); {hint}")


def period_ns(cfg: Config) -> int:
    """The control period in integer nanoseconds, round(1e9 / loop.rate_hz)."""
    return int(round(1e9 / cfg.loop.rate_hz))


def check_cross(cfg: Config) -> None:
    """Constraints between keys that would otherwise fail later, inside the run."""
    ref = cfg.reference
    if 2 * ref.ramp_s >= ref.duration_s:
        raise ConfigError(f"reference.ramp_s = {ref.ramp_s!r}: two ramps must fit in "
                          f"reference.duration_s = {ref.duration_s!r}")
    s = cfg.safety
    if s.envelope_min_m >= s.envelope_max_m:
        raise ConfigError(f"safety.envelope_min_m = {s.envelope_min_m!r} must be below "
                          f"safety.envelope_max_m = {s.envelope_max_m!r}")
    both = sorted(set(cfg.plant_sim.truth_parameters) & set(cfg.plant_sim.mismatch))
    if both:
        raise ConfigError(f"plant_sim.truth_parameters and plant_sim.mismatch both set "
                          f"{', '.join(both)}: give the truth's value or a factor on the "
                          f"design's, not both")
    if ref.kind == "polar":
        _check_polar(cfg)
    else:
        _check_reference_band(cfg)


def _check_polar(cfg: Config) -> None:
    """A polar part (reference.kind = "polar"): the profile file is read and checked now
    (`rtctl.config.profile_file.check_profile`: readable, finite, periodic, within the
    stroke, not too steep for the slew limit; ProfileError names the file, the line and the
    reason, exit 78), so every command refuses a bad file at load, before anything runs.

    The lobes/harmonics rule of the machining part does not apply (reference.lobes and
    reference.harmonics are not the polar part's). Nyquist: a Fourier section names its
    highest harmonic n, and n · rpm / 60 must stay below loop.rate_hz / 2 (refused, naming
    the file and the section). A table section has no highest harmonic: its periodic cubic
    spline is C² with a spectrum that decays as n⁻⁴ but never ends, and its point count
    bounds only what the table resolves (72 points every 5° would "reach" harmonic 36, 1.8
    kHz at 3000 rpm, for a smooth oval). What can be followed at the rate is then bounded by
    the steepness check (the tip speed the amplifier's slew limit allows), not by Nyquist."""
    from rtctl.config.profile_file import ProfileError, check_profile  # scipy: polar only

    ref, nyquist_hz = cfg.reference, cfg.loop.rate_hz / 2
    prof = check_profile(cfg)
    for i, sec in enumerate(prof.sections):
        if sec.angles_rad or not sec.harmonics:
            continue
        order = max(n for n, _, _ in sec.harmonics)
        f_hz = ref.rpm / 60.0 * order
        if f_hz >= nyquist_hz:
            raise ProfileError(
                f"reference.profile_file {prof.source}: section {i + 1}'s highest harmonic "
                f"{order} at reference.rpm = {ref.rpm!r} gives {f_hz:g} Hz: the profile "
                f"must stay below half the control rate (loop.rate_hz / 2 = {nyquist_hz:g} "
                f"Hz); drop the harmonic, lower reference.rpm or raise loop.rate_hz")


def _check_reference_band(cfg: Config) -> None:
    """The reference's highest frequency must lie below the Nyquist frequency rate_hz / 2."""
    ref, nyquist_hz = cfg.reference, cfg.loop.rate_hz / 2
    if ref.kind == "paper":
        f_hz, what = ref.frequency_hz, f"reference.frequency_hz = {ref.frequency_hz!r} Hz"
    else:
        order = max([1] + [h[0] for h in ref.harmonics])
        f_hz = ref.rpm / 60.0 * ref.lobes * order
        what = (f"reference.rpm = {ref.rpm!r}, reference.lobes = {ref.lobes!r}"
                + (f", highest harmonic order {order}" if order > 1 else "")
                + f" give {f_hz:g} Hz")
    if not math.isfinite(f_hz) or f_hz >= nyquist_hz:
        raise ConfigError(f"{what}: the profile must stay below half the control rate "
                          f"(loop.rate_hz / 2 = {nyquist_hz:g} Hz); lower the profile's "
                          f"frequency or raise loop.rate_hz")
