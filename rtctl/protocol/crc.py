"""Table-driven CRC-8 and the end-to-end (E2E) frame checksum of the rtctl protocol.

The protocol uses **CRC-8/AUTOSAR** (the CRC of AUTOSAR E2E Profile 2):

    width 8, poly 0x2F (x^8 + x^5 + x^3 + x^2 + x + 1), init 0xFF,
    refin = refout = False, xorout 0xFF, check("123456789") = 0xDF.

0x2F is chosen over the SAE-J1850 polynomial 0x1D because it has the factor (x + 1)
(an even number of terms), so every odd number of bit errors is detected, and its
Hamming distance is 4 up to 119 data bits, which covers every frame here (at most
2 + 11 bytes = 104 bits).  0x1D has 5 terms and no such guarantee.

The frame CRC (byte 0 of every frame) is computed, like AUTOSAR E2E Profile 1 in
Data ID mode "both", over

    DataID low byte, DataID high byte, payload[1], ..., payload[n-1]

where DataID = the frame's 11-bit arbitration ID.  The Data ID is not transmitted; a
frame that is replayed or mis-routed under another ID therefore fails the CRC (except
for the unavoidable 1/256 collision of an 8-bit check).

CurrentCommand_FD (up to 64 bytes, 24 look-ahead setpoints) is beyond any 8-bit CRC's
Hamming-distance-4 reach (0x2F's ends at a 127-bit codeword; CRC-8 cannot go past 119 data
bits at HD 4): that frame carries **CRC-16/CCITT-FALSE** instead, the CRC of AUTOSAR E2E
Profile 5 (the profile for CAN FD frames),

    width 16, poly 0x1021, init 0xFFFF, refin = refout = False, xorout 0x0000,
    check("123456789") = 0x29B1,

in bytes 0..1 (low byte first), over the same Data ID + payload[2], ..., payload[n-1].
0x1021 = (x + 1)(a primitive polynomial of degree 15): every odd number of bit errors is
detected and the Hamming distance is 4 up to 32751 data bits (a 64-byte frame is 528 bits
with its Data ID).

All functions are pure; tables are plain tuples built by `make_crc8_table` and
`make_crc16_table`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Crc8Params:
    """Parameters of a non-reflected CRC-8 in the Rocksoft/`reveng` catalogue notation."""

    name: str
    poly: int
    init: int
    xorout: int
    check: int  # CRC of the ASCII bytes b"123456789"


CRC8_AUTOSAR = Crc8Params(name="CRC-8/AUTOSAR", poly=0x2F, init=0xFF, xorout=0xFF, check=0xDF)
CRC8_SAE_J1850 = Crc8Params(name="CRC-8/SAE-J1850", poly=0x1D, init=0xFF, xorout=0xFF, check=0x4B)
PROTOCOL_CRC = CRC8_AUTOSAR


@dataclass(frozen=True, slots=True)
class Crc16Params:
    """Parameters of a non-reflected CRC-16 (Rocksoft/`reveng` catalogue notation)."""

    name: str
    poly: int
    init: int
    xorout: int
    check: int  # CRC of the ASCII bytes b"123456789"


CRC16_CCITT_FALSE = Crc16Params(name="CRC-16/CCITT-FALSE", poly=0x1021, init=0xFFFF,
                                xorout=0x0000, check=0x29B1)
#: The CRC of the frames too long for CRC-8's Hamming distance 4 (CurrentCommand_FD).
PROTOCOL_CRC16 = CRC16_CCITT_FALSE


def make_crc8_table(poly: int) -> tuple[int, ...]:
    """Return the 256-entry lookup table of a non-reflected CRC-8 with generator `poly`.

    table[i] is the register after shifting byte i through the divider:
    crc_next = table[crc ^ byte].
    """
    if not 0 < poly <= 0xFF:
        raise ValueError(f"CRC-8 polynomial must be 1..0xFF, got {poly:#x}")
    table = []
    for i in range(256):
        reg = i
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        table.append(reg)
    return tuple(table)


def crc8_register(table: tuple[int, ...], register: int, data: bytes | bytearray) -> int:
    """Shift `data` through the CRC register (no final xor); returns the new register."""
    for byte in data:
        register = table[register ^ byte]
    return register


def crc8(data: bytes | bytearray, params: Crc8Params, table: tuple[int, ...]) -> int:
    """Complete CRC-8 of `data`: init, table-driven update, final xor."""
    return crc8_register(table, params.init, data) ^ params.xorout


def data_id_bytes(arbitration_id: int) -> bytes:
    """The 2-byte Data ID of a frame: its 11-bit arbitration ID, low byte first."""
    if not 0 <= arbitration_id <= 0x7FF:
        raise ValueError(f"standard (11-bit) arbitration ID expected, got {arbitration_id:#x}")
    return bytes((arbitration_id & 0xFF, arbitration_id >> 8))


def frame_crc_seed(arbitration_id: int, params: Crc8Params, table: tuple[int, ...]) -> int:
    """CRC register after init and the Data ID: the per-message start value of the hot path."""
    return crc8_register(table, params.init, data_id_bytes(arbitration_id))


def frame_crc(
    arbitration_id: int, payload: bytes | bytearray, params: Crc8Params, table: tuple[int, ...]
) -> int:
    """E2E CRC of a frame: CRC over Data ID + payload[1:] (byte 0, the CRC slot, excluded)."""
    seed = frame_crc_seed(arbitration_id, params, table)
    return crc8_register(table, seed, payload[1:]) ^ params.xorout


def make_crc16_table(poly: int) -> tuple[int, ...]:
    """256-entry table of a non-reflected CRC-16 with generator `poly`, for the update
    reg = ((reg << 8) & 0xFFFF) ^ table[(reg >> 8) ^ byte]."""
    if not 0 < poly <= 0xFFFF:
        raise ValueError(f"CRC-16 polynomial must be 1..0xFFFF, got {poly:#x}")
    table = []
    for i in range(256):
        reg = i << 8
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & 0xFFFF if reg & 0x8000 else (reg << 1) & 0xFFFF
        table.append(reg)
    return tuple(table)


def crc16_register(table: tuple[int, ...], register: int, data: bytes | bytearray) -> int:
    """Shift `data` through the CRC-16 register (no final xor); returns the new register."""
    for byte in data:
        register = ((register << 8) & 0xFFFF) ^ table[(register >> 8) ^ byte]
    return register


def crc16(data: bytes | bytearray, params: Crc16Params, table: tuple[int, ...]) -> int:
    """Complete CRC-16 of `data`: init, table-driven update, final xor."""
    return crc16_register(table, params.init, data) ^ params.xorout


def frame_crc16_seed(arbitration_id: int, params: Crc16Params, table: tuple[int, ...]) -> int:
    """CRC-16 register after init and the Data ID (the CRC-16 frames' start value)."""
    return crc16_register(table, params.init, data_id_bytes(arbitration_id))


def frame_crc16(arbitration_id: int, payload: bytes | bytearray, params: Crc16Params,
                table: tuple[int, ...]) -> int:
    """E2E CRC-16 of a frame: over Data ID + payload[2:] (bytes 0..1, the CRC, excluded)."""
    seed = frame_crc16_seed(arbitration_id, params, table)
    return crc16_register(table, seed, payload[2:]) ^ params.xorout
