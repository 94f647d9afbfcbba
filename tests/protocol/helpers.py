"""Shared test helpers: an independent bit-serial CRC reference and hypothesis settings."""

from __future__ import annotations

from hypothesis import HealthCheck, settings

# Deterministic hypothesis runs (seeded): same examples on every machine, no example DB.
SEEDED = settings(
    derandomize=True,
    database=None,
    deadline=None,
    max_examples=300,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


def crc8_bitwise(data: bytes, poly: int, init: int, xorout: int) -> int:
    """CRC-8 by bit-serial polynomial division (LFSR), one message bit at a time, MSB first.

    Deliberately a different formulation from the table-driven code under test.
    """
    reg = init
    for byte in data:
        for i in range(7, -1, -1):
            feedback = ((reg >> 7) & 1) ^ ((byte >> i) & 1)
            reg = (reg << 1) & 0xFF
            if feedback:
                reg ^= poly
    return reg ^ xorout


def e2e_crc_reference(arbitration_id: int, payload_after_crc: bytes) -> int:
    """Protocol CRC (CRC-8/AUTOSAR) over Data ID (low, high) + payload bytes 1..n-1."""
    data_id = bytes((arbitration_id & 0xFF, arbitration_id >> 8))
    return crc8_bitwise(data_id + payload_after_crc, 0x2F, 0xFF, 0xFF)


def crc16_bitwise(data: bytes, poly: int, init: int, xorout: int) -> int:
    """CRC-16 by bit-serial polynomial division, MSB first (independent of the table code)."""
    reg = init
    for byte in data:
        for i in range(7, -1, -1):
            feedback = ((reg >> 15) & 1) ^ ((byte >> i) & 1)
            reg = (reg << 1) & 0xFFFF
            if feedback:
                reg ^= poly
    return reg ^ xorout


def e2e_crc16_reference(arbitration_id: int, payload_after_crc: bytes) -> int:
    """CurrentCommand_FD's CRC (CRC-16/CCITT-FALSE) over Data ID (low, high) + bytes 2..n-1."""
    data_id = bytes((arbitration_id & 0xFF, arbitration_id >> 8))
    return crc16_bitwise(data_id + payload_after_crc, 0x1021, 0xFFFF, 0x0000)
