"""`rtctl replay LOG`: a rerun recording of a controller log, truth log or session folder.

Exactly one output: `--save OUT.rrd`, `--spawn` (start a local viewer) or `--connect [URL]`
(a running viewer). With none of them the recording is saved next to the log: `LOG.rrd` for
a file (`controller.mcap` -> `controller.rrd`), `replay.rrd` inside a session folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.commands.inspect_cmd import open_log
from rtctl.host.cli import CommandError
from rtctl.host.exitcodes import EX_CANTCREAT, EX_UNAVAILABLE
from rtctl.logtools.replay import send_replay
from rtctl.recording.live import DEFAULT_CONNECT_URL, RerunSpec


def register(sub) -> None:
    p = sub.add_parser(
        "replay", help="turn a log or session folder into a rerun recording",
        description="Send a log to rerun with a layout (reference, tip, error, field, current, "
                    "H-M loop, loop timing) on timeline t (loop clock, duration). One output: "
                    "--save OUT.rrd, --spawn or --connect [URL]; default: save LOG.rrd next "
                    "to the log file, or replay.rrd inside a session folder. Exit codes: 0 "
                    "ok, 65 unreadable log, 66 no such log, 69 no viewer to connect to, "
                    "73 cannot write OUT.")
    p.add_argument("log", metavar="LOG", help="controller or truth .mcap, or a session folder")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--save", metavar="OUT.rrd", help="write a .rrd file")
    out.add_argument("--spawn", action="store_true", help="start a local viewer and stream to it")
    out.add_argument("--connect", nargs="?", const=DEFAULT_CONNECT_URL, metavar="URL",
                     help=f"stream to a running viewer (default {DEFAULT_CONNECT_URL})")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="send every N-th control cycle and truth sample (default 1: all)")
    p.add_argument("--loop-window", type=float, default=0.02, metavar="S",
                   help="H-M loop view shows the last S seconds before the cursor "
                        "(default 0.02)")
    p.set_defaults(func=run)


def default_rrd_path(log_path: Path) -> Path:
    """``LOG.rrd`` beside a file, ``replay.rrd`` inside a folder."""
    return log_path / "replay.rrd" if log_path.is_dir() else log_path.with_suffix(".rrd")


def output_spec(args: argparse.Namespace, log_path: Path) -> RerunSpec:
    if args.spawn:
        return RerunSpec("spawn")
    if args.connect:
        return RerunSpec("connect", args.connect)
    return RerunSpec("save", str(Path(args.save) if args.save else default_rrd_path(log_path)))


def run(args: argparse.Namespace) -> int:
    if args.every < 1:
        raise CommandError(f"--every {args.every}: must be at least 1", 2)
    log = open_log(args.log)
    spec = output_spec(args, log.path)
    if spec.kind == "save" and not Path(spec.arg).resolve().parent.is_dir():
        raise CommandError(f"{spec.arg}: cannot write: folder {Path(spec.arg).parent} does not "
                           f"exist", EX_CANTCREAT)
    try:
        stats = send_replay(log, spec, every=args.every, loop_window_s=args.loop_window)
    except (RuntimeError, OSError) as e:
        code = EX_CANTCREAT if spec.kind == "save" else EX_UNAVAILABLE
        raise CommandError(f"{spec.arg or spec.kind}: rerun output failed: {e}", code) from None
    total = sum(stats.rows.values())
    where = spec.arg if spec.kind == "save" else f"{spec.kind} {spec.arg}".strip()
    print(f"replay       {log.path} [{log.kind}] -> {where}: {len(stats.rows)} entities, "
          f"{total} rows" + ("" if log.complete else " (log incomplete: readable part)"))
    return 0
