"""CRC-8: catalogue check values, table vs bit-serial reference, Data ID, Hamming distance."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rtctl.protocol.crc import (
    CRC8_AUTOSAR,
    CRC8_SAE_J1850,
    CRC16_CCITT_FALSE,
    PROTOCOL_CRC,
    PROTOCOL_CRC16,
    crc8,
    crc16,
    data_id_bytes,
    frame_crc,
    frame_crc16,
    frame_crc16_seed,
    frame_crc_seed,
    make_crc8_table,
    make_crc16_table,
)
from tests.protocol.helpers import crc8_bitwise, crc16_bitwise

CHECK_INPUT = b"123456789"


@pytest.mark.parametrize(
    ("params", "expected"), [(CRC8_AUTOSAR, 0xDF), (CRC8_SAE_J1850, 0x4B)]
)
def test_published_check_values(params, expected):
    table = make_crc8_table(params.poly)
    assert params.check == expected
    assert crc8(CHECK_INPUT, params, table) == expected
    assert crc8_bitwise(CHECK_INPUT, params.poly, params.init, params.xorout) == expected


def test_protocol_uses_autosar_polynomial():
    assert (PROTOCOL_CRC.poly, PROTOCOL_CRC.init, PROTOCOL_CRC.xorout) == (0x2F, 0xFF, 0xFF)


def test_table_matches_bitwise_reference_on_random_data():
    rng = np.random.default_rng(20240611)
    for params in (CRC8_AUTOSAR, CRC8_SAE_J1850):
        table = make_crc8_table(params.poly)
        for _ in range(500):
            data = rng.integers(0, 256, size=int(rng.integers(0, 70)), dtype=np.uint8).tobytes()
            expected = crc8_bitwise(data, params.poly, params.init, params.xorout)
            assert crc8(data, params, table) == expected


def test_table_entries_are_the_polynomial_division_of_each_byte():
    table = make_crc8_table(0x2F)
    assert (table[0], table[1], table[2], table[3]) == (0x00, 0x2F, 0x5E, 0x71)
    assert all(table[a ^ b] == table[a] ^ table[b] for a in range(256) for b in (1, 0x40, 0x80))
    assert len(set(table)) == 256  # a CRC table is a permutation of 0..255


def test_invalid_polynomial_rejected():
    with pytest.raises(ValueError):
        make_crc8_table(0x100)


def test_data_id_is_arbitration_id_low_byte_first():
    assert data_id_bytes(0x110) == b"\x10\x01"
    assert data_id_bytes(0x7FF) == b"\xff\x07"
    with pytest.raises(ValueError):
        data_id_bytes(0x800)


def test_frame_crc_depends_on_arbitration_id():
    table = make_crc8_table(PROTOCOL_CRC.poly)
    payload = bytes.fromhex("0015c01dfeff0000")
    crcs = {frame_crc(arb, payload, PROTOCOL_CRC, table) for arb in range(0x100, 0x150)}
    assert len(crcs) > 60  # 80 IDs; different Data IDs give (almost always) different CRCs
    assert frame_crc(0x110, payload, PROTOCOL_CRC, table) == 0xD7  # golden, see test_builders


def test_frame_crc_ignores_byte0():
    table = make_crc8_table(PROTOCOL_CRC.poly)
    a = frame_crc(0x120, b"\x00\x01\x02", PROTOCOL_CRC, table)
    b = frame_crc(0x120, b"\xff\x01\x02", PROTOCOL_CRC, table)
    assert a == b


def test_seed_is_register_after_data_id():
    table = make_crc8_table(PROTOCOL_CRC.poly)
    seed = frame_crc_seed(0x130, PROTOCOL_CRC, table)
    assert seed ^ PROTOCOL_CRC.xorout == crc8(b"\x30\x01", PROTOCOL_CRC, table)


def _error_syndromes(n_bytes: int) -> list[int]:
    """CRC change caused by flipping each single bit of a frame of `n_bytes` (incl. CRC byte).

    CRC is affine: crc(m ^ e) ^ crc(m) depends on e only; errors in the CRC byte itself
    change the check by that bit.  An error pattern is undetected iff the XOR of its bit
    syndromes is zero.
    """
    table = make_crc8_table(PROTOCOL_CRC.poly)
    base = bytes(n_bytes)
    ref = frame_crc(0x110, base, PROTOCOL_CRC, table)
    syndromes = [1 << bit for bit in range(8)]  # bit errors in byte 0 (the transmitted CRC)
    for i in range(8, 8 * n_bytes):
        flipped = bytearray(base)
        flipped[i // 8] ^= 1 << (i % 8)
        syndromes.append(frame_crc(0x110, flipped, PROTOCOL_CRC, table) ^ ref)
    return syndromes


@pytest.mark.parametrize("n_bytes", [8, 12])
def test_all_one_two_three_bit_errors_detected(n_bytes):
    """Hamming distance >= 4 over the whole transmitted frame (classic 8 B and FD 12 B)."""
    syn = _error_syndromes(n_bytes)
    assert all(s != 0 for s in syn)
    assert len(set(syn)) == len(syn)  # no two single-bit syndromes cancel
    syn_set = set(syn)
    for a, b in itertools.combinations(range(len(syn)), 2):
        third = syn[a] ^ syn[b]
        # a third bit c (c != a, b) with syn[c] == syn[a] ^ syn[b] would be undetected
        assert third not in syn_set or syn.index(third) in (a, b)


def test_sixteen_byte_tip_frame_keeps_distance_four_on_every_used_bit():
    """TipPosition_FD grew to 16 bytes (the spindle encoder): 120 payload bits + 8 CRC bits is
    one bit beyond 0x2F's HD-4 reach (a codeword of 127 bits). The one undetected error of
    up to three bits is the pair (CRC bit 0, frame bit 15), 127 bits apart, and bit 15 is
    unused in TipPosition_FD: no used bit can change undetected by 1, 2 or 3 bit errors."""
    from rtctl.protocol import load_protocol

    syn = _error_syndromes(16)
    pairs = [(a, b) for a, b in itertools.combinations(range(len(syn)), 2) if syn[a] == syn[b]]
    assert pairs == [(0, 15)]                       # syndrome index 15 = frame bit 15
    index = {v: i for i, v in enumerate(syn)}
    assert len(index) == len(syn) - 1
    for a, b in itertools.combinations(range(len(syn)), 2):
        c = index.get(syn[a] ^ syn[b])
        assert c is None or c in (a, b) or {a, b, c} >= {0, 15}
    layout = load_protocol(fd=True).spec("TipPosition").layout
    used = {f.start_bit + i for f in layout.fields for i in range(f.length_bits)}
    assert layout.length_bytes == 16 and 15 not in used and len(used) == 127


def test_crc16_check_value_and_table():
    table = make_crc16_table(CRC16_CCITT_FALSE.poly)
    assert crc16(CHECK_INPUT, CRC16_CCITT_FALSE, table) == 0x29B1 == CRC16_CCITT_FALSE.check
    assert crc16_bitwise(CHECK_INPUT, 0x1021, 0xFFFF, 0) == 0x29B1
    rng = np.random.default_rng(20261223)
    for _ in range(300):
        data = rng.integers(0, 256, size=int(rng.integers(0, 70)), dtype=np.uint8).tobytes()
        assert crc16(data, CRC16_CCITT_FALSE, table) == crc16_bitwise(data, 0x1021, 0xFFFF, 0)
    assert frame_crc16(0x120, b"\x00\x00\x01", CRC16_CCITT_FALSE, table) == frame_crc16(
        0x120, b"\xff\xff\x01", CRC16_CCITT_FALSE, table)       # bytes 0..1 are the CRC


def _crc16_syndromes(n_bytes: int) -> list[int]:
    """As _error_syndromes for CurrentCommand_FD's CRC-16 (bytes 0..1 transmitted)."""
    table = make_crc16_table(PROTOCOL_CRC16.poly)
    base = bytes(n_bytes)
    ref = frame_crc16(0x120, base, PROTOCOL_CRC16, table)
    syndromes = [1 << bit for bit in range(16)]
    for i in range(16, 8 * n_bytes):
        flipped = bytearray(base)
        flipped[i // 8] ^= 1 << (i % 8)
        syndromes.append(frame_crc16(0x120, flipped, PROTOCOL_CRC16, table) ^ ref)
    return syndromes


@pytest.mark.parametrize("n_bytes", [12, 16, 20, 24, 32, 48, 64])
def test_fd_command_crc16_distance_four_at_every_length(n_bytes):
    """Every 1-, 2- and 3-bit error of a CurrentCommand_FD of any length (up to 64 bytes,
    24 setpoints: 528 bits with the Data ID) changes the CRC-16: the single-bit syndromes
    are distinct and non-zero, and no two of them XOR to a third."""
    syn = _crc16_syndromes(n_bytes)
    assert all(s != 0 for s in syn) and len(set(syn)) == len(syn)
    syn_set = set(syn)
    for a, b in itertools.combinations(range(len(syn)), 2):
        assert syn[a] ^ syn[b] not in syn_set
    # and why 3 can never cancel: 0x1021 has the factor x + 1, every syndrome has odd weight
    assert all(bin(s).count("1") % 2 == 1 for s in syn)


def test_crc8_would_not_protect_the_fd_command():
    """The reason for the CRC-16: CRC-8/AUTOSAR's syndromes repeat every 127 bits of the
    serial stream, so over a frame longer than 16 bytes some two-bit errors go undetected;
    the 20-byte command of protocol 2 had such holes between used bits (current_uA bit 16
    and lookahead4 bit 145, ...)."""
    syn = _error_syndromes(20)
    holes = [(a, b) for a, b in itertools.combinations(range(len(syn)), 2) if syn[a] == syn[b]]
    assert len(holes) == 33 and (16, 145) in holes


def test_hot_path_crc16_is_the_table_crc():
    """The encoder and decoder use binascii.crc_hqx (C) from the Data ID's register."""
    import binascii

    table = make_crc16_table(0x1021)
    rng = np.random.default_rng(3)
    for _ in range(300):
        data = rng.integers(0, 256, size=int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
        seed = frame_crc16_seed(0x120, PROTOCOL_CRC16, table)
        assert binascii.crc_hqx(data, seed) ^ PROTOCOL_CRC16.xorout == frame_crc16(
            0x120, b"\0\0" + data, PROTOCOL_CRC16, table)
