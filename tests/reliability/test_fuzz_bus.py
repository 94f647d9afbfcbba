"""Bad input on the bus while RUNNING: random and mutated frames between the cycles of a
lockstep session, beside the emulator's valid ones.

Every injected frame is classified by an oracle written from the decoder's documented rules
(unknown ID → wrong format → bad length → bad CRC; an exact repeat of the newest valid frame
is a stale repeat). Frames whose CRC would pass by chance get their CRC byte spoiled, so no
injected frame can change the decoder's state and the session must be bit-identical to the
clean one. Asserted: no exception escapes; the loop's rejection counts equal the oracle's by
kind; every valid frame is accepted; no forged frame reaches the amplifier; the truth
trajectory equals the clean run's; the loop reaches DONE with no fault.
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.protocol import MESSAGE_KINDS, REJECT_KINDS, FrameDecoder, load_protocol
from rtctl.protocol.crc import frame_crc, frame_crc16
from rtctl.protocol.spec import LOOKAHEAD_CAPACITY, current_command_length_bytes
from rtctl.recording.record import LoopState
from rtctl.runtime.safety import Request
from tests.reliability.lockstep import Lockstep, fault_events, limit_violations

SETS = ["reference.duration_s=0.5", "reference.ramp_s=0.05"]
START_S = 0.005
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
CATEGORIES = ("random", "bit_flip", "truncate", "extend", "wrong_id", "format_swap",
              "duplicate")
WEIGHTS = np.array([30, 20, 10, 5, 15, 10, 10], dtype=float) / 100


def oracle(protocol, msg: can.Message) -> str | None:
    """Rejection kind by the decoder's rules 1–4; None if the frame would pass them."""
    spec = protocol.by_id.get(msg.arbitration_id)
    if spec is None or msg.is_extended_id:
        return "unknown_id"
    if msg.is_fd != spec.is_fd or msg.is_remote_frame or msg.is_error_frame:
        return "wrong_format"
    if spec.crc_bits == 16:                 # CurrentCommand_FD: its length follows its count
        return _oracle_crc16(protocol, msg)
    if len(msg.data) != spec.length_bytes:
        return "bad_length"
    if frame_crc(msg.arbitration_id, msg.data, protocol.crc_params,
                 protocol.crc_table) != msg.data[0]:
        return "bad_crc"
    return None


def _oracle_crc16(protocol, msg: can.Message) -> str | None:
    """Rules 3–4 for the CRC-16 command frame: a length some look-ahead count needs, the
    CRC-16 (low byte first), then the length its own lookahead_n (byte 11) needs."""
    most = LOOKAHEAD_CAPACITY[True]
    lengths = {current_command_length_bytes(True, n) for n in range(most + 1)}
    data = bytes(msg.data)
    if len(data) not in lengths:
        return "bad_length"
    crc = frame_crc16(msg.arbitration_id, data, protocol.crc16_params, protocol.crc16_table)
    if crc != data[0] | data[1] << 8:
        return "bad_crc"
    n = data[11]
    if n > most or current_command_length_bytes(True, n) != len(data):
        return "bad_length"
    return None


class Fuzzer:
    """Makes `per_cycle` bad frames a cycle from the valid frames it overhears on the bus."""

    def __init__(self, protocol, seed: int, per_cycle: int, total: int) -> None:
        self.p = protocol
        self.rng = np.random.default_rng(seed)
        self.per_cycle = per_cycle
        self.left = total
        self.ids = sorted(protocol.by_id)
        self.valid: dict[int, can.Message] = {}       # newest valid frame per ID
        self.expected = dict.fromkeys(REJECT_KINDS, 0)
        self.by_category = dict.fromkeys(CATEGORIES, 0)
        self.tip_id = protocol.spec("TipPosition").arbitration_id
        self.amp_id = protocol.spec("AmplifierStatus").arbitration_id

    def overhear(self, bus: can.BusABC) -> None:
        while (m := bus.recv(0.0)) is not None:
            self.valid[m.arbitration_id] = m

    def __call__(self, ls: Lockstep, t_ns: int) -> None:
        self.overhear(ls.injector)
        if ls.state != LoopState.RUNNING or not self.valid or self.left <= 0:
            return
        n = min(self.per_cycle, self.left)
        cats = self.rng.choice(len(CATEGORIES), size=n, p=WEIGHTS)
        for c in cats:
            msg, kind = self._make(CATEGORIES[c])
            ls.injector.send(msg)
            self.expected[kind] += 1
            self.by_category[CATEGORIES[c]] += 1
        self.left -= n

    # ---------------------------------------------------------------- frames
    def _make(self, category: str) -> tuple[can.Message, str]:
        rng = self.rng
        if category == "duplicate":
            src = self.valid.get(self.tip_id if rng.random() < 0.7 else self.amp_id)
            if src is not None:
                return _copy(src), "stale_repeat"
            category = "random"
        if category == "random":
            msg = self._random()
        else:
            msg = self._mutate(category, self.valid[self._valid_id()])
        kind = oracle(self.p, msg)
        if kind is None:                   # the CRC passes by chance: spoil it
            data = bytearray(msg.data)
            data[0] ^= 0xFF
            msg = _copy(msg, data=data)
            kind = oracle(self.p, msg)
        return msg, kind

    def _valid_id(self) -> int:
        keys = sorted(self.valid)
        return keys[int(self.rng.integers(len(keys)))]

    def _random(self) -> can.Message:
        rng = self.rng
        is_fd = bool(rng.random() < 0.5)
        n = int(rng.choice(FD_LENGTHS)) if is_fd else int(rng.integers(0, 9))
        extended = rng.random() < 0.05
        arb = (int(rng.integers(0, 2**29)) if extended else
               int(rng.choice(self.ids)) if rng.random() < 0.8 else int(rng.integers(0, 0x800)))
        remote = (not is_fd) and rng.random() < 0.03
        return can.Message(arbitration_id=arb, is_extended_id=extended, is_fd=is_fd,
                           is_remote_frame=remote, is_error_frame=bool(rng.random() < 0.02),
                           data=b"" if remote else rng.integers(0, 256, n, np.uint8).tobytes(),
                           dlc=n)

    def _mutate(self, category: str, src: can.Message) -> can.Message:
        rng = self.rng
        data = bytearray(src.data)
        if category == "bit_flip":
            flips = rng.choice(8 * len(data), size=int(rng.integers(1, 4)), replace=False)
            for bit in flips:
                data[bit // 8] ^= 1 << (bit % 8)
            if rng.random() < 0.2:         # and sometimes one bit of the 11-bit ID
                return _copy(src, data=data,
                             arbitration_id=src.arbitration_id ^ (1 << int(rng.integers(11))))
            return _copy(src, data=data)
        if category == "truncate":
            return _copy(src, data=data[:int(rng.integers(0, len(data)))])
        if category == "extend":
            data += rng.integers(0, 256, int(rng.integers(1, 5)), np.uint8).tobytes()
            return _copy(src, data=data, is_fd=src.is_fd or len(data) > 8)
        if category == "wrong_id":
            others = [i for i in self.ids if i != src.arbitration_id]
            return _copy(src, arbitration_id=others[int(rng.integers(len(others)))])
        return _copy(src, is_fd=not src.is_fd)                      # format_swap


def _copy(msg: can.Message, **changes) -> can.Message:
    fields = dict(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                  is_fd=msg.is_fd, is_remote_frame=msg.is_remote_frame,
                  is_error_frame=msg.is_error_frame, data=bytes(msg.data))
    fields.update(changes)
    fields["data"] = bytes(fields["data"])
    return can.Message(**fields)


def _session(cfg, sched, inject=None) -> Lockstep:
    ls = Lockstep(cfg, sched)
    ls.inject = inject
    ls.run_until(START_S)
    ls.request(Request.START)
    ls.run_to_rest(cfg.reference.duration_s + 0.1)
    ls.close()
    return ls


@pytest.fixture(scope="module", params=[False, True], ids=["classic", "fd"])
def setup(request):
    cfg = load_config(sets=[*SETS, f"can.fd={'true' if request.param else 'false'}",
                            ])
    sched = design_schedule(cfg)
    clean = _session(cfg, sched)
    assert clean.state == LoopState.DONE
    return cfg, sched, clean


def fuzz_session(setup, total: int, seed: int):
    cfg, sched, clean = setup
    cycles = int(round(cfg.reference.duration_s * cfg.loop.rate_hz))
    per_cycle = -(-total // (cycles - 10))
    assert per_cycle + 4 <= 256                  # the loop reads every frame each cycle
    fuzz = Fuzzer(load_protocol(fd=cfg.can.fd), seed, per_cycle, total)
    ls = _session(cfg, sched, fuzz)
    return ls, fuzz, clean


def check_fuzz(ls: Lockstep, fuzz: Fuzzer, clean: Lockstep, total: int) -> None:
    assert fuzz.left == 0 and sum(fuzz.expected.values()) == total
    assert all(n > 0 for n in fuzz.by_category.values()), fuzz.by_category
    got = dict(zip(REJECT_KINDS, np.asarray(ls.loop.busio.rejected).tolist(), strict=True))
    assert got == fuzz.expected
    for kind in ("unknown_id", "wrong_format", "bad_length", "bad_crc", "stale_repeat"):
        assert fuzz.expected[kind] > 0, kind
    acc = dict(zip(MESSAGE_KINDS, ls.loop.busio.decoder.accepted.tolist(), strict=True))
    ref = dict(zip(MESSAGE_KINDS, clean.loop.busio.decoder.accepted.tolist(), strict=True))
    assert acc == ref and acc["Control"] == 0                      # only the valid frames
    assert ls.emu.stats.commands == ls.loop.counters.cycles        # no forged command
    assert ls.emu.stats.commands_superseded == 0
    ev = ls.sink.event_array()
    assert len(fault_events(ev)) == 0 and ls.state == LoopState.DONE
    assert ev[-1]["cause"] == b"schedule complete"
    assert limit_violations(ls.sink.cycles(), ls.cfg) == 0
    assert np.array_equal(np.array(ls.truth.tip_m), np.array(clean.truth.tip_m))
    assert np.array_equal(ls.sink.cycles()["current_cmd_A"],
                          clean.sink.cycles()["current_cmd_A"])


def test_100k_bad_frames_while_running(setup):
    total = 100_000 if not setup[0].can.fd else 20_000
    ls, fuzz, clean = fuzz_session(setup, total, seed=20240)
    check_fuzz(ls, fuzz, clean, total)


def test_oracle_agrees_with_the_decoder_on_its_own():
    """The oracle and the decoder, frame by frame, on fresh decoders (no bus, no loop)."""
    rng_seed = 7
    for fd in (False, True):
        p = load_protocol(fd=fd)
        fuzz = Fuzzer(p, rng_seed, 1, 1)
        from rtctl.protocol import build_amplifier_status, build_tip_position, to_can_message
        fuzz.valid = {
            p.spec("TipPosition").arbitration_id: to_can_message(build_tip_position(
                p, 1234, valid=True, counter=3, sample_time_us=5 if fd else None)),
            p.spec("AmplifierStatus").arbitration_id: to_can_message(
                build_amplifier_status(p, 0.5, state=1, fault_code=0, counter=3)),
        }
        for _ in range(3000):
            d = FrameDecoder(p)
            for m in fuzz.valid.values():
                assert d.decode(m) is not None
            before = d.counts.copy()
            cat = CATEGORIES[int(fuzz.rng.choice(len(CATEGORIES), p=WEIGHTS))]
            msg, kind = fuzz._make(cat)
            assert d.decode(msg) is None
            assert REJECT_KINDS[int(np.argmax(d.counts - before))] == kind
            assert (d.counts - before).sum() == 1
