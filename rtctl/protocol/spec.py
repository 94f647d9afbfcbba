"""Loading the DBC into a `Protocol`: the seven active messages at configured IDs.

`load_protocol(ids, fd)` reads `rtctl.dbc` (package data), picks the classic or CAN FD
variant of the two data frames, re-addresses every message to `ids`, checks that the DBC
agrees with the codec (signal sets, layout rules, enum tables) and compiles the fast
layouts.  Nothing is cached at module level: every call returns a fresh, independent
`Protocol`, so loading twice is fine.
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass, fields
from enum import IntEnum
from pathlib import Path
from types import MappingProxyType

import cantools
from cantools.database.can import Database, Message

from rtctl.protocol.crc import (
    PROTOCOL_CRC,
    PROTOCOL_CRC16,
    Crc8Params,
    Crc16Params,
    frame_crc16_seed,
    frame_crc_seed,
    make_crc8_table,
    make_crc16_table,
)
from rtctl.protocol.frames import ENUM_SIGNALS
from rtctl.protocol.layout import MessageLayout, compile_layout

# Logical message kinds, in the fixed order used by per-message arrays (e.g. the decoder's
# `accepted` and `last_counters`).
MESSAGE_KINDS: tuple[str, ...] = (
    "Control",
    "TipPosition",
    "CurrentCommand",
    "AmplifierStatus",
    "ControllerHeartbeat",
    "Sync",
    "SpindleAngle",
)


class MessageKind(IntEnum):
    """Index of each logical message in MESSAGE_KINDS (and in `Protocol.specs`)."""

    CONTROL = 0
    TIP_POSITION = 1
    CURRENT_COMMAND = 2
    AMPLIFIER_STATUS = 3
    CONTROLLER_HEARTBEAT = 4
    SYNC = 5
    SPINDLE_ANGLE = 6


# Signal order of the raw value tuples, per DBC message. Must equal the DBC's signal set.
SIGNAL_ORDER: dict[str, tuple[str, ...]] = {
    "Control": ("crc", "counter", "command"),
    "TipPosition": ("crc", "counter", "valid", "saturated", "sensor_fault", "position_nm",
                    "sample_tag"),
    "TipPosition_FD": (
        "crc", "counter", "valid", "saturated", "sensor_fault", "position_nm", "sample_tag",
        "sample_time_us", "encoder_count", "spindle_revolution",
    ),
    "SpindleAngle": ("crc", "counter", "spindle_revolution", "encoder_count", "sample_tag_lo"),
    "CurrentCommand": ("crc", "counter", "enable", "mode", "current_uA", "lookahead_n",
                       "lookahead1_64uA"),
    "CurrentCommand_FD": ("crc", "counter", "enable", "mode", "current_uA", "lookahead_n",
                          *(f"lookahead{i}_64uA" for i in range(1, 25)), "command_time_us"),
    "AmplifierStatus": ("crc", "counter", "state", "measured_current_uA", "fault_code",
                        "lookahead_active", "lookahead_played"),
    "ControllerHeartbeat": ("crc", "counter", "state", "fault_code"),
    "Sync": ("crc", "counter", "sync_counter"),
    "Sync_FD": ("crc", "counter", "sync_counter"),
}

#: Spindle revolutions on the wire are counted modulo this (classic SpindleAngle: 4 bits;
#: TipPosition_FD: 8 bits), by bus kind (fd).
SPINDLE_REVOLUTION_MODULUS = {False: 16, True: 256}
#: Default arbitration ID of the classic SpindleAngle frame (right after TipPosition in
#: priority); `ids_from_can_config` takes can.spindle_angle_id when the section has one.
SPINDLE_ANGLE_ID = 0x112

#: Look-ahead setpoints a CurrentCommand carries: one in the classic frame's spare 16 bits,
#: 24 in the FD frame at its longest, 64 bytes (docs/protocol.md, "Look-ahead").
LOOKAHEAD_CAPACITY = {False: 1, True: 24}
#: The payload lengths CAN FD has (DLC 0..15).
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
#: Messages whose frame length follows a count signal: DBC name -> (the count signal, the
#: bytes before the counted int16 slots). CurrentCommand_FD is sent at the shortest CAN FD
#: length that holds its lookahead_n differences (12 + 2 n bytes used), so the 4 setpoints
#: of the old 20-byte frame still cost 20 bytes on the wire and only a longer look-ahead
#: pays for its bits.
VARIABLE_LENGTH: dict[str, tuple[str, int]] = {"CurrentCommand_FD": ("lookahead_n", 12)}
#: Messages whose E2E check is CRC-16 (bytes 0..1) instead of CRC-8 (rtctl.protocol.crc).
CRC16_MESSAGES = frozenset({"CurrentCommand_FD"})


def fd_length_bytes(used_bytes: int) -> int:
    """The shortest CAN FD payload length that holds `used_bytes` bytes."""
    for n in FD_LENGTHS:
        if n >= used_bytes:
            return n
    raise ValueError(f"{used_bytes} bytes do not fit a CAN FD frame (at most 64)")


def current_command_length_bytes(fd: bool, lookahead_n: int) -> int:
    """Payload length (bytes) of a CurrentCommand carrying `lookahead_n` setpoints: classic
    8; FD the shortest FD length holding 12 + 2 n bytes (12 for none, 20 for 3..4, 64 for
    19..24)."""
    if not 0 <= lookahead_n <= LOOKAHEAD_CAPACITY[bool(fd)]:
        raise ValueError(f"a {'CAN FD' if fd else 'classic'} CurrentCommand carries 0.."
                         f"{LOOKAHEAD_CAPACITY[bool(fd)]} look-ahead setpoints, got "
                         f"{lookahead_n}")
    if not fd:
        return 8
    return fd_length_bytes(VARIABLE_LENGTH["CurrentCommand_FD"][1] + 2 * lookahead_n)
#: Unit of a look-ahead difference on the wire, µA (64 µA: ±2.097 A per period in int16).
LOOKAHEAD_UNIT_UA = 64

# CAN FD variant of each per-cycle data frame (sent at the classic message's ID when fd=True).
FD_VARIANTS: dict[str, str] = {
    "TipPosition": "TipPosition_FD",
    "CurrentCommand": "CurrentCommand_FD",
    "Sync": "Sync_FD",
}


@dataclass(frozen=True, slots=True)
class ProtocolIds:
    """11-bit arbitration IDs of the seven messages (lower ID = higher bus priority; SYNC
    highest, as in CANopen; the spindle's angle right after the tip it was sampled with)."""

    control_id: int = 0x100
    tip_position_id: int = 0x110
    current_command_id: int = 0x120
    amplifier_status_id: int = 0x130
    controller_heartbeat_id: int = 0x140
    sync_id: int = 0x080
    spindle_angle_id: int = SPINDLE_ANGLE_ID

    def __post_init__(self) -> None:
        values = [getattr(self, f.name) for f in fields(self)]
        for f, v in zip(fields(self), values, strict=True):
            if not isinstance(v, int) or not 0 <= v <= 0x7FF:
                raise ValueError(f"{f.name} must be an 11-bit ID 0..0x7FF, got {v!r}")
        if len(set(values)) != len(values):
            raise ValueError(f"arbitration IDs must be distinct, got {values}")

    def by_kind(self) -> dict[str, int]:
        """Arbitration ID of each kind in MESSAGE_KINDS."""
        return dict(zip(MESSAGE_KINDS, (getattr(self, f.name) for f in fields(self)), strict=True))


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """One active message: where it is on the bus and how it is laid out."""

    kind: str  # logical name, one of MESSAGE_KINDS
    index: int  # position of `kind` in MESSAGE_KINDS
    dbc_name: str  # DBC message name (e.g. "TipPosition_FD")
    arbitration_id: int
    layout: MessageLayout
    crc_seed: int  # CRC register after init + Data ID (see crc.frame_crc_seed)
    counter_index: int  # position of "counter" in the raw value tuple
    crc_bits: int = 8  # 8: CRC-8 in byte 0; 16: CRC-16 in bytes 0..1 (CRC16_MESSAGES)
    #: variable length (VARIABLE_LENGTH): (raw index of the count, length in bytes by count);
    #: None: always layout.length_bytes
    lengths_by_count: tuple[int, tuple[int, ...]] | None = None

    def frame_length(self, raws) -> int:
        """Payload length (bytes) of the frame with raw values `raws` (layout order)."""
        if self.lengths_by_count is None:
            return self.layout.length_bytes
        index, lengths = self.lengths_by_count
        return lengths[raws[index]]

    @property
    def is_fd(self) -> bool:
        return self.layout.is_fd

    @property
    def length_bytes(self) -> int:
        return self.layout.length_bytes


@dataclass(frozen=True, slots=True, eq=False)
class Protocol:
    """The loaded protocol. `database` holds the seven active messages at the configured IDs.

    Compared and hashed by identity (eq=False): two loads are distinct objects.
    """

    database: Database
    ids: ProtocolIds
    fd: bool
    crc_params: Crc8Params
    crc_table: tuple[int, ...]
    specs: tuple[MessageSpec, ...]  # in MESSAGE_KINDS order
    by_id: MappingProxyType  # arbitration ID -> MessageSpec
    crc16_params: Crc16Params = PROTOCOL_CRC16
    crc16_table: tuple[int, ...] = ()

    def spec(self, kind: str) -> MessageSpec:
        """Spec of logical message `kind` (one of MESSAGE_KINDS)."""
        return self.specs[MESSAGE_KINDS.index(kind)]

    def message(self, kind: str) -> Message:
        """The re-addressed cantools Message of logical `kind`."""
        return self.database.get_message_by_name(self.spec(kind).dbc_name)


def default_dbc_path() -> Path:
    """Path of the packaged rtctl.dbc."""
    return Path(str(importlib.resources.files("rtctl.protocol").joinpath("rtctl.dbc")))


def load_dbc(path: Path | None = None) -> Database:
    """The DBC as written (all ten messages at their file IDs), freshly parsed."""
    return cantools.database.load_file(str(path or default_dbc_path()), strict=True)


def _check_enums(message: Message, kind: str) -> None:
    """Raise ValueError if a VAL_ table disagrees with the codec's IntEnum."""
    for (enum_kind, signal_name), enum in ENUM_SIGNALS.items():
        if enum_kind != kind:
            continue
        table = message.get_signal_by_name(signal_name).choices or {}
        dbc = {int(k): str(v).upper() for k, v in table.items()}
        codec = {m.value: m.name for m in enum}
        if dbc != codec:
            raise ValueError(f"{message.name}.{signal_name}: DBC VAL_ {dbc} != codec {codec}")


def _check_e2e_slots(layout: MessageLayout, crc_bits: int) -> None:
    """CRC must be byte 0 (CRC-8, covering bytes 1..n-1) or bytes 0..1 (CRC-16, covering
    bytes 2..n-1), and the counter 4 bits wide."""
    crc = layout.fields[layout.index("crc")]
    counter = layout.fields[layout.index("counter")]
    if (crc.start_bit, crc.length_bits, crc.is_signed) != (0, crc_bits, False):
        raise ValueError(f"{layout.name}: crc must occupy bits 0..{crc_bits - 1}")
    if counter.length_bits != 4 or counter.is_signed:
        raise ValueError(f"{layout.name}: counter must be an unsigned 4-bit signal")


def ids_from_can_config(can_cfg) -> ProtocolIds:
    """ProtocolIds from a `[can]` configuration section (anything with the *_id fields;
    sync_id defaults to 0x080 and spindle_angle_id to SPINDLE_ANGLE_ID when the section has
    none)."""
    return ProtocolIds(can_cfg.control_id, can_cfg.tip_position_id, can_cfg.current_command_id,
                       can_cfg.amplifier_status_id, can_cfg.controller_heartbeat_id,
                       getattr(can_cfg, "sync_id", 0x080),
                       getattr(can_cfg, "spindle_angle_id", SPINDLE_ANGLE_ID))


def load_protocol(
    ids: ProtocolIds | None = None, fd: bool = False, dbc_path: Path | None = None
) -> Protocol:
    """Load the DBC and build the active protocol.

    ids: arbitration IDs (default ProtocolIds()).  fd: use TipPosition_FD (16 bytes, with
    the spindle encoder), CurrentCommand_FD (20..64 bytes by its look-ahead count, CRC-16)
    and Sync_FD for the per-cycle frames;
    the other messages stay classic frames, which an FD bus carries too (SpindleAngle is
    loaded but not sent there).
    """
    ids = ProtocolIds() if ids is None else ids
    source = load_dbc(dbc_path)
    table = make_crc8_table(PROTOCOL_CRC.poly)
    table16 = make_crc16_table(PROTOCOL_CRC16.poly)
    messages, specs = [], []
    for index, (kind, arb_id) in enumerate(ids.by_kind().items()):
        dbc_name = FD_VARIANTS[kind] if fd and kind in FD_VARIANTS else kind
        message = source.get_message_by_name(dbc_name)
        if message.is_fd != (dbc_name != kind) or message.is_extended_frame:
            raise ValueError(f"{dbc_name}: unexpected frame format in DBC")
        message.frame_id = arb_id
        _check_enums(message, kind)
        layout = compile_layout(message, SIGNAL_ORDER[dbc_name])
        crc_bits = 16 if dbc_name in CRC16_MESSAGES else 8
        _check_e2e_slots(layout, crc_bits)
        seed = (frame_crc16_seed(arb_id, PROTOCOL_CRC16, table16) if crc_bits == 16
                else frame_crc_seed(arb_id, PROTOCOL_CRC, table))
        specs.append(MessageSpec(kind, index, dbc_name, arb_id, layout, seed,
                                 layout.index("counter"), crc_bits,
                                 _lengths_by_count(dbc_name, layout)))
        messages.append(message)
    database = Database(
        messages=messages,
        nodes=source.nodes,
        buses=source.buses,
        version=source.version,
        dbc_specifics=source.dbc,
        strict=True,
    )
    return Protocol(
        database=database,
        ids=ids,
        fd=fd,
        crc_params=PROTOCOL_CRC,
        crc_table=table,
        specs=tuple(specs),
        by_id=MappingProxyType({s.arbitration_id: s for s in specs}),
        crc16_params=PROTOCOL_CRC16,
        crc16_table=table16,
    )


def _lengths_by_count(dbc_name: str, layout: MessageLayout):
    """MessageSpec.lengths_by_count of a VARIABLE_LENGTH message (None for the others),
    checked against the layout: every counted slot i lies inside the length for count i."""
    if dbc_name not in VARIABLE_LENGTH:
        return None
    count_name, head_bytes = VARIABLE_LENGTH[dbc_name]
    count = layout.fields[layout.index(count_name)]
    lengths = tuple(fd_length_bytes(head_bytes + 2 * n) for n in range(count.maximum + 1))
    if lengths[-1] != layout.length_bytes:
        raise ValueError(f"{dbc_name}: {count.maximum} slots need {lengths[-1]} bytes, the "
                         f"DBC says {layout.length_bytes}")
    slots = [f for f in layout.fields if f.name.startswith("lookahead") and f.name != count_name]
    for i, f in enumerate(sorted(slots, key=lambda f: f.start_bit), start=1):
        if f.start_bit != 8 * head_bytes + 16 * (i - 1) or f.length_bits != 16:
            raise ValueError(f"{dbc_name}.{f.name}: slot {i} must be bits "
                             f"{8 * head_bytes + 16 * (i - 1)}..+16")
    others = [f for f in layout.fields if f not in slots]
    if any(f.start_bit + f.length_bits > 8 * head_bytes for f in others):
        raise ValueError(f"{dbc_name}: the fixed signals must lie in bytes 0..{head_bytes - 1}")
    return layout.index(count_name), lengths
