"""Generate the reference tables of docs/protocol.md from the DBC, so the doc cannot drift.

`render_protocol_markdown(db)` renders every message of the DBC (signal bit layout, range,
enum values) and the bus-load table.  The committed document holds this output between
BEGIN_MARKER and END_MARKER; a test checks they are identical.  Regenerate with

    python -m rtctl.protocol.gendoc docs/protocol.md
"""

from __future__ import annotations

from cantools.database.can import Database, Message, Signal

from rtctl.protocol.busload import bus_load, frame_time_s, most_lookahead, standard_load_cases
from rtctl.protocol.spec import FD_VARIANTS

BEGIN_MARKER = "<!-- BEGIN GENERATED: python -m rtctl.protocol.gendoc docs/protocol.md -->"
END_MARKER = "<!-- END GENERATED -->"


def _fmt_number(x: float | int | None) -> str:
    if x is None:
        return ""
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def _signal_row(sig: Signal) -> str:
    first_byte, last_byte = sig.start // 8, (sig.start + sig.length - 1) // 8
    kind = ("int" if sig.is_signed else "uint") + str(sig.length)
    values = ", ".join(f"{int(k)}={v}" for k, v in (sig.choices or {}).items())
    cells = [
        f"`{sig.name}`",
        str(sig.start),
        str(sig.length),
        f"{first_byte}" if first_byte == last_byte else f"{first_byte}..{last_byte}",
        kind + (" LE" if sig.byte_order == "little_endian" else " BE"),
        _fmt_number(sig.scale),
        _fmt_number(sig.offset),
        sig.unit or "",
        f"{_fmt_number(sig.minimum)} .. {_fmt_number(sig.maximum)}",
        values,
    ]
    return "| " + " | ".join(cells) + " |"


def _message_section(message: Message) -> list[str]:
    receivers = sorted({r for s in message.signals for r in s.receivers})
    base = next((k for k, v in FD_VARIANTS.items() if v == message.name), None)
    if base is None:
        id_text = f"0x{message.frame_id:03X}"
    else:
        id_text = f"the {base} ID on an FD bus (file placeholder 0x{message.frame_id:03X})"
    fmt = "CAN FD, bit-rate switch" if message.is_fd else "classic CAN"
    lines = [
        f"### {message.name}",
        "",
        f"- ID: {id_text}",
        f"- Direction: {', '.join(message.senders)} -> {', '.join(receivers)}",
        f"- Length: {message.length} bytes, {fmt}",
        f"- {message.comment or ''}".rstrip(),
        "",
        "| Signal | Start bit | Length | Bytes | Type | Scale | Offset | Unit | Range | Values |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_signal_row(s) for s in sorted(message.signals, key=lambda s: s.start)]
    return lines + [""]


def _load_section() -> list[str]:
    lines = [
        "### Bus load (worst-case bit stuffing, generated from rtctl.protocol.busload)",
        "",
        "Two data frames per cycle (TipPosition + CurrentCommand) plus AmplifierStatus and",
        "ControllerHeartbeat at 100 Hz each (classic frames); \"+ SpindleAngle\": the classic",
        "SpindleAngle frame (6 B) every cycle too. On FD buses the spindle angle rides in",
        "TipPosition_FD (16 B, always counted) and CurrentCommand_FD is as long as its",
        "look-ahead needs; \"sync\": a Sync frame (4 B, FD on an FD bus) every cycle too.",
        "",
        "| Case | Data frame times (µs) | Load |",
        "|---|---|---|",
    ]
    for case in standard_load_cases():
        times = [frame_time_s(n, case.data_frames_fd, case.nominal_bit_rate_bps,
                              case.data_bit_rate_bps)
                 for n in (case.data_length_bytes, case.command_length_bytes) if n is not None]
        load = bus_load(case)
        verdict = "" if load <= 0.8 else (" (over 80 %)" if load <= 1.0 else " (does not fit)")
        shown = " + ".join(f"{t * 1e6:.1f}" for t in times)
        lines.append(f"| {case.label} | {shown} | {load * 100:.1f} %{verdict} |")
    lines += [
        "",
        "The most look-ahead setpoints a CAN FD bus carries (generated from",
        "rtctl.protocol.busload.most_lookahead; nominal 1 Mbit/s, the data rate in the column;",
        "\"–\": not even a command without look-ahead fits). Each cell: at most 80 % load /",
        "at most 100 % (the load check's limit). The spindle angle costs nothing extra on FD.",
        "",
        "| Loop rate | SYNC | 2 Mbit/s | 5 Mbit/s | 8 Mbit/s |",
        "|---|---|---|---|---|",
    ]
    for rate_Hz in (2000.0, 3000.0, 4000.0, 5000.0):
        for sync in (False, True):
            cells = []
            for data_bps in (2e6, 5e6, 8e6):
                pair = [most_lookahead(rate_Hz, 1e6, data_bps, sync=sync, limit=limit)
                        for limit in (0.8, 1.0)]
                cells.append(" / ".join("–" if n < 0 else str(n) for n in pair))
            lines.append(f"| {rate_Hz / 1000:g} kHz | {'yes' if sync else 'no'} | "
                         + " | ".join(cells) + " |")
    return lines + [""]


def render_protocol_markdown(db: Database) -> str:
    """The generated section of docs/protocol.md (without the markers) for database `db`."""
    lines = ["## Message reference (generated from rtctl.dbc)", ""]
    for message in sorted(db.messages, key=lambda m: (m.frame_id, m.name)):
        lines += _message_section(message)
    lines += _load_section()
    return "\n".join(lines)


def replace_generated(document: str, generated: str) -> str:
    """`document` with the text between the markers replaced by `generated`."""
    head, sep, rest = document.partition(BEGIN_MARKER)
    _old, sep2, tail = rest.partition(END_MARKER)
    if not sep or not sep2:
        raise ValueError("document lacks the BEGIN/END GENERATED markers")
    return f"{head}{BEGIN_MARKER}\n{generated}\n{END_MARKER}{tail}"
