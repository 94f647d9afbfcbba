"""`rtctl log recover IN OUT`: rewrite a cut-short MCAP log into a complete one.

Exit codes: 0 the input was complete (OUT is a rewrite of it), 3 some of the input was lost
(OUT holds every complete chunk before the cut), 1 nothing was recoverable (no OUT is left),
2 OUT is IN, 65 IN is not an MCAP file, 66 IN does not exist, 73 OUT cannot be written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.host.cli import CommandError, print_json
from rtctl.host.exitcodes import EX_CANTCREAT, EX_DATAERR, EX_FAIL, EX_LOSSY, EX_NOINPUT, EX_OK
from rtctl.logtools.salvage import COMPLETE, EMPTY, LOSSY, salvage
from rtctl.recording.scan import LogError

_EXIT = {COMPLETE: EX_OK, LOSSY: EX_LOSSY, EMPTY: EX_FAIL}


def register(sub) -> None:
    p = sub.add_parser("log", help="log file tools (recover)")
    lsub = p.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    r = lsub.add_parser(
        "recover", help="rewrite a truncated MCAP log into a complete, indexed one",
        description="Copy every readable record of IN (schemas, channels, messages, "
                    "metadata, attachments of every complete chunk) into a new MCAP at OUT "
                    "with summary and index, and say how much was kept. Exit codes: 0 IN was "
                    "already complete (OUT is a rewrite), 3 lossy (the tail after the last "
                    "complete chunk was lost), 1 nothing recovered (OUT is not written), 2 OUT "
                    "is IN, 65 IN is not MCAP, 66 IN missing, 73 OUT cannot be written.")
    r.add_argument("input", metavar="IN", help="the cut-short .mcap")
    r.add_argument("output", metavar="OUT", help="the complete .mcap to write")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=run_recover)


def _check_paths(src: Path, dst: Path) -> None:
    if not src.exists():
        raise CommandError(f"{src}: no such file", EX_NOINPUT)
    if dst.exists() and dst.resolve() == src.resolve():
        raise CommandError(f"{dst}: OUT is IN; recover writes a new file", 2)
    if not dst.parent.is_dir():
        raise CommandError(f"{dst}: cannot write: folder {dst.parent} does not exist",
                           EX_CANTCREAT)


def run_recover(args: argparse.Namespace) -> int:
    src, dst = Path(args.input), Path(args.output)
    _check_paths(src, dst)
    try:
        result = salvage(src, dst)
    except LogError as e:
        raise CommandError(str(e), EX_DATAERR) from None
    except OSError as e:
        raise CommandError(f"{e.filename or dst}: cannot write: {e.strerror or e}",
                           EX_CANTCREAT) from None
    summary = result.as_dict()
    summary["in"] = str(src)
    if args.json:
        print_json(summary)
    else:
        print_summary(summary)
    return _EXIT[result.status]


def print_summary(s: dict) -> None:
    kept = s["bytes_in"] - s["bytes_unreadable"]
    pct = 100.0 * kept / s["bytes_in"] if s["bytes_in"] else 0.0
    if s["status"] == EMPTY:
        print(f"recover      {s['in']}: nothing recovered ({s['error']}); no output written")
        return
    what = {COMPLETE: "input was complete; rewritten",
            LOSSY: f"input cut short ({s['error']}); lost {s['bytes_unreadable']} bytes"}
    print(f"recover      {s['in']} -> {s['out']}: {what[s['status']]}")
    print(f"kept         {s['messages_kept']} messages, {s['metadata_kept']} metadata, "
          f"{s['attachments_kept']} attachments; {kept} of {s['bytes_in']} bytes "
          f"({pct:.1f} %)")
    if s["kind"] is not None:
        span = ("" if s["t_first_s"] is None else
                f", t = {s['t_first_s']:.4f} .. {s['t_last_s']:.4f} s")
        print(f"reads back   {s['kind']} log, {s['records']} records{span}")
