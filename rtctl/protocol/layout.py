"""Bit layouts compiled from the DBC: the fast path beside cantools.

A `MessageLayout` is built from a cantools `Message` (the DBC stays the source of truth)
and packs/unpacks *raw* integer signal values with one `int.from_bytes` and a shift and
mask per signal.  It supports exactly what this protocol uses -- little-endian (Intel)
integer signals with scale 1 and offset 0 -- and refuses anything else at compile time.
`tests/protocol/test_layout.py` proves it agrees with cantools byte for byte.

Range constraints are the DBC's [min|max] and, for signals with a VAL_ table, the set
of defined enum values.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from cantools.database.can import Message


@dataclass(frozen=True, slots=True)
class FieldLayout:
    """One raw integer signal: bits [start_bit, start_bit + length_bits) little-endian."""

    name: str
    start_bit: int
    length_bits: int
    is_signed: bool
    minimum: int
    maximum: int
    choices: frozenset[int] | None  # defined VAL_ values, None when the signal has no table

    @property
    def mask(self) -> int:
        return (1 << self.length_bits) - 1

    def accepts(self, raw: int) -> bool:
        """True when `raw` is inside [minimum, maximum] and, for enums, a defined value."""
        if not self.minimum <= raw <= self.maximum:
            return False
        return self.choices is None or raw in self.choices

    def constrains(self) -> bool:
        """True when some bit pattern of the field is rejected by `accepts`."""
        if self.is_signed:
            lo, hi = -(1 << (self.length_bits - 1)), (1 << (self.length_bits - 1)) - 1
        else:
            lo, hi = 0, self.mask
        if self.minimum > lo or self.maximum < hi:
            return True
        return self.choices is not None and len(self.choices) < hi - lo + 1


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """Pack/unpack of one message's raw values, in the order of `fields`."""

    name: str
    length_bytes: int
    is_fd: bool
    fields: tuple[FieldLayout, ...]
    # Hot-path tables derived from `fields` (see compile_layout).
    extract: tuple[tuple[int, int, int], ...]  # (shift, mask, sign_bit or 0) per field
    bounds: tuple[tuple[int, int, frozenset[int] | None], ...]  # (min, max, choices) per field
    checks: tuple[tuple[int, FieldLayout], ...]  # (index, field) of constraining fields
    unpack_word: Callable[[int], list[int]]  # payload as a little-endian int -> raw values

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def index(self, name: str) -> int:
        """Position of signal `name` in the raw value tuple."""
        return self.names.index(name)

    def unpack(self, data: bytes | bytearray) -> list[int]:
        """Raw signal values from a payload of `length_bytes` bytes (not checked here)."""
        return self.unpack_word(int.from_bytes(data, "little"))

    def first_violation(self, raws: Sequence[int]) -> str | None:
        """Name of the first signal whose raw value the DBC rejects, or None when all pass.

        Only signals that can fail (`FieldLayout.constrains`) are checked.
        """
        for i, field in self.checks:
            if not field.accepts(raws[i]):
                return field.name
        return None

    def check_all(self, raws: Sequence[int]) -> None:
        """Raise ValueError naming the signal when any raw value is outside its DBC range."""
        if len(raws) != len(self.fields):
            raise ValueError(f"{self.name}: {len(self.fields)} values expected, got {len(raws)}")
        for field, raw in zip(self.fields, raws, strict=True):
            if not field.accepts(raw):
                raise ValueError(
                    f"{self.name}.{field.name} = {raw} outside DBC range "
                    f"[{field.minimum}, {field.maximum}]"
                    + ("" if field.choices is None else f" / enum {sorted(field.choices)}")
                )

    def pack(self, raws: Sequence[int]) -> bytes:
        """Payload bytes from raw values, range-checked like `check_all`; unused bits 0."""
        if len(raws) != len(self.fields):
            self.check_all(raws)  # raises with the count mismatch
        word = 0
        for (shift, mask, _sign), (lo, hi, choices), raw in zip(
            self.extract, self.bounds, raws, strict=True
        ):
            if raw < lo or raw > hi or (choices is not None and raw not in choices):
                self.check_all(raws)  # raises, naming the signal
            word |= (raw & mask) << shift
        return word.to_bytes(self.length_bytes, "little")


def _as_int(value: float | int | None, what: str) -> int:
    if value is None or int(value) != value:
        raise ValueError(f"{what} must be an integer, got {value!r}")
    return int(value)


def compile_field(message: Message, name: str) -> FieldLayout:
    """Compile one signal; raise ValueError if it is not a scale-1 little-endian integer."""
    sig = message.get_signal_by_name(name)
    where = f"{message.name}.{name}"
    if sig.byte_order != "little_endian" or sig.is_float or sig.is_multiplexer:
        raise ValueError(f"{where}: only little-endian integer signals are supported")
    if sig.scale != 1 or sig.offset != 0:
        raise ValueError(f"{where}: scale 1 and offset 0 required (raw == physical in DBC)")
    choices = None if not sig.choices else frozenset(int(k) for k in sig.choices)
    return FieldLayout(
        name=name,
        start_bit=sig.start,
        length_bits=sig.length,
        is_signed=sig.is_signed,
        minimum=_as_int(sig.minimum, f"{where} minimum"),
        maximum=_as_int(sig.maximum, f"{where} maximum"),
        choices=choices,
    )


def compile_unpack(extract: Sequence[tuple[int, int, int]]) -> Callable[[int], list[int]]:
    """One expression per signal, no loop: `word -> [raw, ...]` for an `extract` table.

    Generated from the table (ints only, so nothing but shifts and masks reaches `eval`); a
    signed field subtracts 2^length when its top bit is set. ~2× cheaper than a loop over
    the table, and the decoder runs it for every received frame."""
    terms = []
    for shift, mask, sign in extract:
        shift, mask, sign = int(shift), int(mask), int(sign)
        term = f"(w >> {shift}) & {mask:#x}"
        if sign:
            top = shift + mask.bit_length() - 1
            term = f"({term}) - ((w >> {top}) & 1) * {mask + 1:#x}"
        terms.append(term)
    return eval(f"lambda w: [{', '.join(terms)}]", {"__builtins__": {}})  # noqa: S307


def compile_layout(message: Message, names: Sequence[str]) -> MessageLayout:
    """Compile `message` into a layout whose raw tuples follow the order `names`.

    `names` must be exactly the message's signal set, so a signal added to or removed from
    the DBC without updating the codec fails loudly at load time.
    """
    present = {s.name for s in message.signals}
    if present != set(names) or len(names) != len(present):
        raise ValueError(f"{message.name}: DBC signals {sorted(present)} != codec {sorted(names)}")
    fields = tuple(compile_field(message, n) for n in names)
    for f in fields:
        if f.start_bit + f.length_bits > 8 * message.length:
            raise ValueError(f"{message.name}.{f.name} exceeds the {message.length}-byte frame")
    extract = tuple(
        (f.start_bit, f.mask, (1 << (f.length_bits - 1)) if f.is_signed else 0) for f in fields
    )
    checks = tuple((i, f) for i, f in enumerate(fields) if f.constrains())
    bounds = tuple((f.minimum, f.maximum, f.choices) for f in fields)
    return MessageLayout(
        name=message.name,
        length_bytes=message.length,
        is_fd=message.is_fd,
        fields=fields,
        extract=extract,
        bounds=bounds,
        checks=checks,
        unpack_word=compile_unpack(extract),
    )
