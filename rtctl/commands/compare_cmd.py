"""`rtctl compare A B ...`: the metrics of several logs or session folders side by side."""

from __future__ import annotations

import argparse

from rtctl.commands.inspect_cmd import open_log, um
from rtctl.host.cli import CommandError, print_json
from rtctl.logtools.report import log_report

#: Table columns: (header, width, cell formatter of one report).
_COLUMNS = (
    ("kind", 10, lambda r: r["kind"]),
    ("complete", 8, lambda r: "yes" if r["complete"] else "NO"),
    ("cycles", 8, lambda r: str(r["cycles"])),
    ("rate Hz", 8, lambda r: _num(r["rate_hz"], "{:.1f}")),
    ("truth RMS um", 12, lambda r: um(r["truth_rms_error_m"])),
    ("truth max um", 12, lambda r: um(r["truth_max_error_m"])),
    ("meas RMS um", 11, lambda r: um(r["measured_rms_error_m"])),
    ("peak A", 7, lambda r: _num(r["peak_current_A"], "{:.3f}")),
    ("late p99 us", 11, lambda r: _num((r["lateness_us"] or {}).get("p99"), "{:.1f}")),
    ("comp p99 us", 11, lambda r: _num((r["compute_us"] or {}).get("p99"), "{:.1f}")),
    ("overruns", 8, lambda r: _num(r["overruns"], "{}")),
    ("dropped", 7, lambda r: _num(r["dropped_records"], "{}")),
    ("faults", 6, lambda r: str(len(r["faults"]))),
    ("state", 7, lambda r: r["final_state"] or "-"),
)


def _num(v, fmt: str) -> str:
    return "-" if v is None else fmt.format(v)


def register(sub) -> None:
    p = sub.add_parser(
        "compare", help="metrics of several logs or session folders side by side",
        description="Inspect each LOG (controller .mcap, truth .mcap or session folder) and "
                    "print one table row per log; --json prints an object keyed by the paths "
                    "as given, each value what `rtctl inspect --json` prints. Exit codes: 0 "
                    "ok, 2 fewer than two logs or one given twice, 65 an unreadable log, 66 a "
                    "missing one.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="two or more logs or session folders")
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by path")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if len(args.logs) < 2:
        raise CommandError("compare needs at least two logs", 2)
    twice = sorted({p for p in args.logs if args.logs.count(p) > 1})
    if twice:
        raise CommandError(f"{twice[0]}: given more than once", 2)
    reports = {path: log_report(open_log(path)) for path in args.logs}
    if args.json:
        print_json(reports)
    else:
        print_table(reports)
    return 0


def print_table(reports: dict[str, dict]) -> None:
    width = max(len("log"), *(len(p) for p in reports))
    print(f"{'log':<{width}} " + " ".join(f"{h:>{w}}" for h, w, _ in _COLUMNS))
    for path, r in reports.items():
        print(f"{path:<{width}} " + " ".join(f"{cell(r):>{w}}" for _, w, cell in _COLUMNS))
