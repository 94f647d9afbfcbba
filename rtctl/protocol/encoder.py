"""`FrameEncoder`: one message kind's encoder with everything pre-bound, for the hot paths.

The builders (`rtctl.protocol.builders`) are the reference: keyword arguments, enum and type
checks, a `Frame` value. A loop that sends the same message every cycle pays for that
generality each time (~2.7 µs a frame here); a `FrameEncoder` looks the layout, the CRC table
and the bounds up once and turns the raw values straight into payload bytes (~0.7 µs). It
produces the same bytes as the builders (tests/protocol/test_encoder.py checks that over
random values of every message) and raises ValueError for the same out-of-range values.

    enc = FrameEncoder(protocol, MessageKind.CURRENT_COMMAND)
    data = enc.payload((counter, enable, mode, current_uA))      # + (command_time_us,) if FD
    bus.send(enc.message(data))

CurrentCommand_FD: the CRC is a CRC-16 in bytes 0..1 and the payload is as long as its
look-ahead count needs (`MessageSpec.frame_length`), as the builders make it. Its CRC runs in
`binascii.crc_hqx` (the standard library's C CRC-16 with poly 0x1021, non-reflected: with the
register seeded by init 0xFFFF and the Data ID it is CRC-16/CCITT-FALSE); the builders keep the
table-driven `rtctl.protocol.crc` code, so the encoder tests compare the two.

Raw values follow the DBC layout order after the CRC: counter first, then the signals
as the builder lists them (`MessageLayout.names[1:]`). They must be ints.
"""

from __future__ import annotations

from binascii import crc_hqx

import can

from rtctl.protocol.spec import MessageKind, Protocol


class FrameEncoder:
    """Pre-bound encoder of one message kind (see the module docstring)."""

    __slots__ = ("arbitration_id", "is_fd", "names", "_fields", "_enums", "_length",
                 "_seed", "_table", "_xorout", "_layout", "_pack", "_crc16", "_var")

    def __init__(self, protocol: Protocol, kind: MessageKind) -> None:
        spec = protocol.specs[kind]
        layout = spec.layout
        if spec.counter_index != 1:
            raise ValueError(f"{spec.dbc_name}: the counter must follow the CRC byte")
        self.arbitration_id = spec.arbitration_id
        self.is_fd = spec.is_fd
        self.names = layout.names[1:]
        # (shift, mask, min, max) per signal after the CRC; enum sets checked separately.
        self._fields = tuple((shift, mask, lo, hi) for (shift, mask, _sign), (lo, hi, _c)
                             in zip(layout.extract[1:], layout.bounds[1:], strict=True))
        self._enums = tuple((i - 1, choices) for i, (_lo, _hi, choices)
                            in enumerate(layout.bounds) if i > 0 and choices is not None)
        self._length = layout.length_bytes
        self._seed = spec.crc_seed
        self._table = protocol.crc_table
        self._xorout = protocol.crc_params.xorout
        self._layout = layout
        self._pack = _compile_pack(self._fields, self._enums)
        self._crc16 = spec.crc_bits == 16
        if self._crc16:
            self._table = protocol.crc16_table
            self._xorout = protocol.crc16_params.xorout
        # variable length: (raw index after the CRC, length by count)
        self._var = (None if spec.lengths_by_count is None
                     else (spec.lengths_by_count[0] - 1, spec.lengths_by_count[1]))

    def payload(self, raws: tuple[int, ...]) -> bytes:
        """Payload bytes (CRC in byte 0) of raw values in layout order, counter first."""
        try:
            word = self._pack(raws)
        except ValueError:                              # wrong number of values
            raise ValueError(f"{self._layout.name}: {len(self._fields)} values "
                             f"({', '.join(self.names)}) expected, got {len(raws)}") from None
        if word is None:
            self._layout.check_all((0, *raws))          # raises, naming the signal
        length = self._length if self._var is None else self._var[1][raws[self._var[0]]]
        try:
            data = word.to_bytes(length, "little")
        except OverflowError:                           # a slot beyond the count's length
            raise ValueError(f"{self._layout.name}: a value beyond the {length} bytes its "
                             f"count needs is not 0") from None
        table, reg = self._table, self._seed
        if self._crc16:
            reg = crc_hqx(data[2:], reg)                # CRC-16/CCITT-FALSE's update, in C
        else:
            for byte in data[1:]:
                reg = table[reg ^ byte]
        return (word | (reg ^ self._xorout)).to_bytes(length, "little")

    def message(self, data: bytes, timestamp_s: float = 0.0) -> can.Message:
        """python-can Message carrying `data` (FD frames with bit-rate switching).

        Arguments by position, in `can.Message`'s order (keywords cost twice as much):
        timestamp, id, is_extended_id, is_remote_frame, is_error_frame, channel, dlc, data,
        is_fd, is_rx (its default), bitrate_switch."""
        fd = self.is_fd
        return can.Message(timestamp_s, self.arbitration_id, False, False, False, None, None,
                           data, fd, True, fd)


def _compile_pack(fields: tuple[tuple[int, int, int, int], ...],
                  enums: tuple[tuple[int, frozenset[int]], ...]):
    """`raws -> word`, or None when a value is outside its DBC range or enum set.

    One generated expression instead of a loop over the fields (like the layout's unpack):
    the bounds test and the shifts are written out with the table's integers."""
    names = [f"r{i}" for i in range(len(fields))]
    bad = [f"{n} < {int(lo)} or {n} > {int(hi)}" for n, (_s, _m, lo, hi) in zip(
        names, fields, strict=True)]
    bad += [f"r{int(i)} not in E{int(i)}" for i, _choices in enums]
    word = " | ".join(f"(({n} & {int(mask):#x}) << {int(shift)})"
                      for n, (shift, mask, _lo, _hi) in zip(names, fields, strict=True))
    src = (f"def pack(raws):\n    {', '.join(names)}, = raws\n"
           f"    if {' or '.join(bad)}:\n        return None\n    return {word}\n")
    scope: dict = {"__builtins__": {}}
    scope.update({f"E{int(i)}": frozenset(int(c) for c in choices) for i, choices in enums})
    exec(src, scope)  # noqa: S102 -- ints only, from the compiled layout
    return scope["pack"]
