"""`rtctl inspect LOG`: what a controller log, truth log or session folder holds.

The JSON keys are those of `rtctl sim --json` where they mean the same (see
`rtctl.logtools.report`), plus `kind`, `path`, `complete`, `files`, `transitions`, `notes`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.host.cli import CommandError, print_json
from rtctl.host.exitcodes import EX_CANTCREAT, EX_DATAERR, EX_NOINPUT
from rtctl.logtools.csv_export import write_records_csv
from rtctl.logtools.plot import log_figure
from rtctl.logtools.report import log_report
from rtctl.logtools.source import CONTROLLER, SESSION, LoadedLog, LogNotFound, load_log
from rtctl.recording.scan import LogError


def register(sub) -> None:
    p = sub.add_parser(
        "inspect", help="report what a log or session folder holds (timing, tracking, faults)",
        description="Read a controller log (MCAP channel /cycle), an emulator truth log "
                    "(/truth) or a session folder (controller.mcap + truth.mcap, as rtctl sim "
                    "writes; then the truth tracking error is reported too) and print "
                    "duration, cycles, achieved rate, lateness and compute statistics, "
                    "overruns, dropped records, tracking error, faults and state transitions. "
                    "A log cut short by a crash is reported from its readable part "
                    "(complete: false). Exit codes: 0 ok, 65 unreadable log, 66 no such "
                    "log, 73 cannot write --plot/--csv.")
    p.add_argument("log", metavar="LOG", help="controller or truth .mcap, or a session folder")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (key names as rtctl sim --json)")
    p.add_argument("--plot", metavar="PNG",
                   help="write a figure (the rtctl sim figure for a session folder: with the "
                        "spindle's angle in the truth, also the part's error against the "
                        "angle and a heat map of revolution x angle)")
    p.add_argument("--csv", metavar="OUT",
                   help="write the records as CSV, header = field names (units in the names); "
                        "for a session folder the cycles go to OUT and the truth to "
                        "OUT-truth.csv")
    p.set_defaults(func=run)


def open_log(path: str) -> LoadedLog:
    """``load_log`` with its errors as one-line ``CommandError`` (66 missing, 65 bad data)."""
    try:
        return load_log(path)
    except LogNotFound as e:
        raise CommandError(str(e), EX_NOINPUT) from None
    except LogError as e:
        raise CommandError(str(e), EX_DATAERR) from None


def truth_csv_path(out: Path) -> Path:
    """Where a session's truth records go when its cycles go to ``out``."""
    return out.with_name(f"{out.stem}-truth{out.suffix or '.csv'}")


def csv_targets(out: Path, log: LoadedLog) -> list[tuple[Path, object, str]]:
    """(file, records, what) for --csv OUT: cycles or truth to OUT; a session's truth beside."""
    if log.kind == CONTROLLER:
        return [(out, log.cycles, "cycle")]
    if log.kind == SESSION:
        return [(out, log.cycles, "cycle"), (truth_csv_path(out), log.truth, "truth")]
    return [(out, log.truth, "truth")]


def _write_outputs(args: argparse.Namespace, log: LoadedLog) -> list[str]:
    """--plot and --csv; returns what was written (one line each)."""
    written = []
    try:
        if args.plot:
            log_figure(args.plot, log, f"rtctl inspect — {log.path}")
            written.append(f"figure {args.plot}")
        if args.csv:
            for out, records, what in csv_targets(Path(args.csv), log):
                n = write_records_csv(out, records)
                written.append(f"csv {out} ({n} {what} records)")
    except OSError as e:
        raise CommandError(f"{e.filename or args.plot or args.csv}: cannot write: "
                           f"{e.strerror or e}", EX_CANTCREAT) from None
    return written


def run(args: argparse.Namespace) -> int:
    log = open_log(args.log)
    report = log_report(log)
    written = _write_outputs(args, log)
    if args.json:
        print_json(report)
    else:
        print_inspect(report)
        for line in written:
            print(f"wrote        {line}")
    return 0


def um(v) -> str:
    """Metres as micrometres with 3 decimals, '-' for None."""
    return "-" if v is None else f"{v * 1e6:.3f}"


def _stats(s: dict | None) -> str:
    if s is None:
        return "-"
    return f"p50 {s['p50']:.1f} p99 {s['p99']:.1f} max {s['max']:.1f} us"


def print_inspect(r: dict) -> None:
    state = "complete" if r["complete"] else "INCOMPLETE (cut short; readable part reported)"
    print(f"log          {r['path']}  [{r['kind']}]  {state}")
    rate = "-" if r["rate_hz"] is None else f"{r['rate_hz']:.1f} Hz"
    dur = "-" if r["duration_s"] is None else f"{r['duration_s']:.4f} s"
    print(f"session      {r['controller'] or '-'}: {r['cycles']} cycles over {dur} at {rate}, "
          f"final state {r['final_state'] or '-'}")
    print(f"scenario     {r['scenario'] or '-'}")
    print(f"tracking     truth RMS {um(r['truth_rms_error_m'])} um, max "
          f"{um(r['truth_max_error_m'])} um (intersample); measured RMS "
          f"{um(r['measured_rms_error_m'])} um")
    rpm = r.get("spindle_rpm")
    if rpm:
        print(f"spindle      {rpm['mean']:.2f} rpm mean (true), min {rpm['min']:.2f}, max "
              f"{rpm['max']:.2f}; {len(r['revolution_rms_error_m'])} revolutions judged")
    peak = "-" if r["peak_current_A"] is None else f"{r['peak_current_A']:.3f} A"
    print(f"current      peak command {peak}, limit violations "
          f"{_or_dash(r['limit_violations'])}")
    print(f"timing       lateness {_stats(r['lateness_us'])}; compute {_stats(r['compute_us'])}")
    print(f"loop         overruns {_or_dash(r['overruns'])}, missing cycles "
          f"{_or_dash(r['missing_cycles'])}, dropped records {_or_dash(r['dropped_records'])}")
    for t in r["transitions"]:
        cause = f" ({t['cause']})" if t["cause"] else ""
        print(f"transition   t = {t['t_s']:.4f} s  {t['from']} -> {t['to']}{cause}")
    for f in r["faults"]:
        print(f"fault        t = {f['t_s']:.4f} s: {f['kind']}")
    for f in r["files"]:
        how = ("complete" if f["complete"] else
               f"cut short, {f['readable_bytes']} of {f['size_bytes']} bytes readable "
               f"({f['error']})")
        print(f"file         {f['path']}: {f['records']} records, {how}")
    for note in r["notes"]:
        print(f"note         {note}")


def _or_dash(v) -> str:
    return "-" if v is None else str(v)
