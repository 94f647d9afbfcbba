"""Fixed-size records the control loop hands to the recorder.

Two record types, each a little-endian numpy structured dtype with a packed, fixed layout
(no alignment padding, so the byte layout is exactly the field list below):

* ``CYCLE_DTYPE`` - one record per control cycle (written to the MCAP channel ``/cycle``).
* ``EVENT_DTYPE`` - one record per state-machine transition (channel ``/events``).

The field tables (``CYCLE_FIELDS``, ``EVENT_FIELDS``) are the single source of truth:
the protobuf schema (``schema.py``), the wire encoder and the reader are all derived from
the dtypes built here. To add a field, append a ``Field`` to the table; nothing else has to
be written twice. Append only (never reorder or delete): the protobuf field numbers follow
the table order, so appending keeps old files readable by field name and number.
"""

from __future__ import annotations

import enum
import keyword
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


class LoopState(enum.IntEnum):
    """Lifecycle state of the control loop, stored in ``CYCLE_DTYPE['state']`` (u1)."""

    IDLE = 0
    ARMED = 1
    RUNNING = 2
    DONE = 3
    FAULT = 4


#: ``CYCLE_DTYPE['flags']`` bit 0: a fresh sensor (tip position) frame arrived this cycle.
FLAG_SENSOR_FRESH = 1 << 0

#: ``flags`` bit 1: the amplifier's newest status says its last period was played from the
#: look-ahead buffer (no command arrived in time).
FLAG_AMP_LOOKAHEAD = 1 << 1
#: ``flags`` bit 2: synchronous cycles (can.sync): this cycle began with a SYNC.
FLAG_SYNC = 1 << 2
#: ``flags`` bit 3: the first cycle after skipped deadlines (a stall or an overrun).
FLAG_RESUMED = 1 << 3
#: ``flags`` bit 4: the sample was older than the design's sensor age by more than half a
#: period and was not fused into the estimate.
FLAG_SAMPLE_STALE = 1 << 4

#: Number of CAN-frame rejection kinds counted in ``CYCLE_DTYPE['rejected']``.
N_REJECT_KINDS = 8

#: Maximum bytes of UTF-8 cause text in an event record (longer text is truncated).
EVENT_CAUSE_BYTES = 48


@dataclass(frozen=True)
class Field:
    """One field of a record layout.

    Attributes:
        name: field name; carries the unit suffix (``_ns``, ``_m``, ``_A`` ...).
        dtype: little-endian numpy type string (``"<i8"``, ``"<f8"``, ``"u1"``, ``"S48"``).
        shape: ``()`` for a scalar, ``(n,)`` for a fixed-length array (repeated in protobuf).
        doc: meaning and unit.
    """

    name: str
    dtype: str
    shape: tuple[int, ...]
    doc: str


CYCLE_FIELDS: tuple[Field, ...] = (
    Field("t_ns", "<i8", (), "loop clock at the start of the cycle [ns]; MCAP log_time"),
    Field("cycle", "<i8", (), "cycle counter since the loop started [-]"),
    Field("lateness_ns", "<i8", (), "wake-up time minus the cycle's deadline [ns]"),
    Field("compute_ns", "<i8", (), "time from wake-up to command sent [ns]"),
    Field("position_meas_m", "<f8", (), "measured tip position (newest sensor frame) [m]"),
    Field("position_ref_m", "<f8", (), "reference tip position r(t) [m]"),
    Field("u_star_A_per_m", "<f8", (), "scheduled open-loop field u*(t) [A/m]"),
    Field("du_A_per_m", "<f8", (), "feedback field correction du = -K dx_hat [A/m]"),
    Field("field_A_per_m", "<f8", (), "total field command after limits [A/m]"),
    Field("current_cmd_A", "<f8", (), "coil current command sent to the amplifier [A]"),
    Field("est_position_m", "<f8", (), "Kalman-filter estimate of the tip position [m]"),
    Field("est_velocity_m_per_s", "<f8", (), "Kalman-filter estimate of tip velocity [m/s]"),
    Field("innovation_m", "<f8", (), "Kalman innovation y - C x_hat_prior [m]"),
    Field("state", "u1", (), "loop state, a LoopState value [-]"),
    Field("fault_flags", "<u4", (), "active fault bitmask (bits defined by runtime.safety)"),
    Field("rejected", "<u4", (N_REJECT_KINDS,), "cumulative rejected CAN frames by kind [-]"),
    Field("correction_A_per_m", "<f8", (), "learning (repetitive) correction, 0 if none [A/m]"),
    Field("flags", "<u4", (), "bit0 SENSOR_FRESH, bit1 AMP_LOOKAHEAD, bit2 SYNC, bit3 RESUMED, "
          "bit4 SAMPLE_STALE (FLAG_* in rtctl.recording.record)"),
    Field("overruns", "<u4", (), "cumulative skipped (overrun) cycles [-]"),
    Field("dropped_records", "<u4", (), "cumulative records the ring refused [-]"),
    Field("schedule_index", "<i8", (), "schedule sample j while RUNNING, -1 otherwise [-]"),
    # Layout 2 (issue 14): timing of the samples and the amplifier's look-ahead.
    Field("sample_age_s", "<f8", (), "age of the position sample this cycle used: sync mode "
          "fixed (SYNC to use + conversion), free-running from the stamps; NaN unknown [s]"),
    Field("clock_offset_s", "<f8", (), "free-running: sensor clock minus loop clock, filtered; "
          "NaN in sync mode [s]"),
    Field("clock_offset_sigma_s", "<f8", (), "uncertainty (1 sigma) of clock_offset_s [s]"),
    Field("lookahead_played", "<u4", (), "periods the amplifier played from its look-ahead "
          "buffer, as it last reported (mod 256) [-]"),
    # Layout 3: the latency-error estimate as the loop ran it (angle-synchronous sessions'
    # nominal follows the spindle, so a log cannot replay it).
    Field("latency_error_s", "<f8", (), "how much longer the loop's latency (sensor + command) "
          "is than designed, from the innovations (LQGController.latency_error_s); NaN while "
          "not RUNNING or before the profile moves [s]"),
    Field("latency_error_sigma_s", "<f8", (), "standard deviation of latency_error_s [s]"),
)

EVENT_FIELDS: tuple[Field, ...] = (
    Field("t_ns", "<i8", (), "loop clock when the transition happened [ns]; MCAP log_time"),
    Field("cycle", "<i8", (), "cycle counter at the transition [-]"),
    Field("from_state", "u1", (), "LoopState before [-]"),
    Field("to_state", "u1", (), "LoopState after [-]"),
    Field("cause_code", "<u4", (), "machine-readable cause (e.g. the fault bit) [-]"),
    Field("cause", f"S{EVENT_CAUSE_BYTES}", (), "short UTF-8 cause text, NUL padded"),
)


def dtype_from_fields(fields: tuple[Field, ...]) -> np.dtype:
    """Build the packed little-endian structured dtype for a field table."""
    return np.dtype([(f.name, f.dtype, f.shape) if f.shape else (f.name, f.dtype) for f in fields])


CYCLE_DTYPE: np.dtype = dtype_from_fields(CYCLE_FIELDS)
EVENT_DTYPE: np.dtype = dtype_from_fields(EVENT_FIELDS)

_STRUCT_CODES = {("i", 8): "q", ("i", 4): "i", ("u", 8): "Q", ("u", 4): "I", ("u", 1): "B",
                 ("f", 8): "d", ("f", 4): "f"}


def struct_format(dtype: np.dtype) -> str:
    """The `struct` format with the byte layout of a packed little-endian record dtype.

    Fields in order, arrays flattened (an (n,) field takes n values), "NNs" for bytes. The
    loop fills its record with one `Struct.pack_into` of plain Python values: ~4× cheaper
    than assigning a tuple to the structured array (which converts field by field)."""
    parts = ["<"]
    for name in dtype.names:
        sub = dtype.fields[name][0]
        base, n = sub.base, math.prod(sub.shape)
        if base.kind == "S":
            parts.append(f"{base.itemsize}s")
            continue
        code = _STRUCT_CODES.get((base.kind, base.itemsize))
        if code is None or base.byteorder == ">":
            raise ValueError(f"{name}: no struct code for {base}")
        parts.append(f"{n}{code}" if n > 1 else code)
    fmt = "".join(parts)
    if struct.calcsize(fmt) != dtype.itemsize:
        raise ValueError(f"{fmt} is {struct.calcsize(fmt)} bytes, the dtype {dtype.itemsize}")
    return fmt


#: Packs one ``CYCLE_DTYPE`` record from its values in field order (``rejected``: 8 values).
#: Positional: the loop uses `record_packer`, which takes the values by field name.
CYCLE_STRUCT = struct.Struct(struct_format(CYCLE_DTYPE))


def record_packer(dtype: np.dtype, order: tuple[str, ...]) -> Callable[..., None]:
    """``pack(buf, v_1, …, v_n)``: one `Struct.pack_into` of a record whose values come in
    ``order`` (field names), written at the fields of those names.

    ``order`` must name every field of ``dtype`` exactly once (an (n,) field takes a sequence
    of n values). The generated body passes the values to `struct_format(dtype)` in the
    dtype's byte order, so the caller's order and the field table's are matched by name once,
    here: reordering the table reorders the body, never the meaning of a value. The
    parameters carry the field names (``help(pack)`` shows them). Built once at start-up;
    a call costs about what the bare positional `pack_into` costs (keyword arguments would
    cost ~2.5× more: they are matched by name on every call)."""
    dtype = np.dtype(dtype)
    names = dtype.names or ()
    if sorted(order) != sorted(names) or len(set(order)) != len(order):
        missing, extra = set(names) - set(order), set(order) - set(names)
        raise ValueError(f"packer order must name every field once: missing {sorted(missing)}, "
                         f"unknown {sorted(extra)}, {len(order)} names for {len(names)} fields")
    for name in names:
        if not name.isidentifier() or keyword.iskeyword(name) or name == "buf":
            raise ValueError(f"field {name!r} cannot be a parameter name of a packer")
    values = [f"*{n}" if dtype.fields[n][0].shape else n for n in names]
    src = (f"def pack(buf, {', '.join(order)}):\n"
           f"    _pack_into(buf, 0, {', '.join(values)})\n")
    scope = {"_pack_into": struct.Struct(struct_format(dtype)).pack_into}
    exec(src, scope)                   # noqa: S102 - source built from validated identifiers
    pack = scope["pack"]
    pack.__doc__ = f"Pack one record into buf at offset 0; values in the order {order}."
    return pack


def new_cycle_record() -> np.void:
    """Return a zeroed, writable cycle record (``np.void`` of ``CYCLE_DTYPE``).

    The loop allocates one at start-up, fills it in place every cycle
    (``rec["t_ns"] = t_ns`` ...) and pushes it; pushing copies it into the ring.
    """
    return np.zeros(1, dtype=CYCLE_DTYPE)[0]


def make_event(
    t_ns: int,
    cycle: int,
    from_state: int,
    to_state: int,
    cause: str = "",
    cause_code: int = 0,
) -> np.void:
    """Build one ``EVENT_DTYPE`` record for a state transition.

    Args:
        t_ns: loop clock at the transition [ns].
        cycle: cycle counter at the transition.
        from_state, to_state: ``LoopState`` values.
        cause: short text; encoded UTF-8 and cut to ``EVENT_CAUSE_BYTES`` bytes on a
            character boundary.
        cause_code: machine-readable cause (e.g. the fault bit that tripped).
    """
    ev = np.zeros(1, dtype=EVENT_DTYPE)[0]
    ev["t_ns"] = t_ns
    ev["cycle"] = cycle
    ev["from_state"] = from_state
    ev["to_state"] = to_state
    ev["cause_code"] = cause_code
    ev["cause"] = encode_cause(cause)
    return ev


def encode_cause(cause: str) -> bytes:
    """UTF-8 encode ``cause``, truncated to ``EVENT_CAUSE_BYTES`` without splitting a char."""
    raw = cause.encode("utf-8")[:EVENT_CAUSE_BYTES]
    return raw.decode("utf-8", errors="ignore").encode("utf-8")


def decode_cause(raw: bytes) -> str:
    """Inverse of ``encode_cause`` (numpy already strips the NUL padding)."""
    return bytes(raw).rstrip(b"\0").decode("utf-8", errors="replace")


@dataclass(frozen=True)
class Event:
    """A state transition read back from a log (see ``EVENT_FIELDS`` for units)."""

    t_ns: int
    cycle: int
    from_state: LoopState | int
    to_state: LoopState | int
    cause_code: int
    cause: str


def _as_state(value: int) -> LoopState | int:
    """Map a raw u1 to ``LoopState`` when it is a known state, else keep the int."""
    try:
        return LoopState(value)
    except ValueError:
        return value


def events_from_array(arr: np.ndarray) -> list[Event]:
    """Convert an ``EVENT_DTYPE`` array into a list of ``Event`` (in array order)."""
    return [
        Event(
            t_ns=int(e["t_ns"]),
            cycle=int(e["cycle"]),
            from_state=_as_state(int(e["from_state"])),
            to_state=_as_state(int(e["to_state"])),
            cause_code=int(e["cause_code"]),
            cause=decode_cause(e["cause"]),
        )
        for e in arr
    ]
