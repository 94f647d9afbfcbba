"""`rtctl schedule show FILE`: what a schedule holds, after verifying it."""

from __future__ import annotations

import argparse

from rtctl.commands.design_cmd import command_summary, print_summary
from rtctl.design.schedule import load_schedule
from rtctl.host.cli import print_json


def register(sub) -> None:
    p = sub.add_parser("schedule", help="inspect schedule files")
    ssub = p.add_subparsers(dest="schedule_command", metavar="ACTION", required=True)
    show = ssub.add_parser("show", help="verify a schedule file and print what it holds",
                           description="Check version, shapes, finiteness and content hash, "
                                       "then print scenario, rate, hold mode, peaks, hash, "
                                       "file size and the configuration it came from; the "
                                       "steps of a time schedule (layout time), or the "
                                       "orbit's grid, speeds, sections, ramps, repeat "
                                       "residual and checks (layout orbit).")
    show.add_argument("file", metavar="FILE")
    show.add_argument("--json", action="store_true", help="print one JSON object")
    show.set_defaults(func=run_show)


def run_show(args: argparse.Namespace) -> int:
    sched = load_schedule(args.file)
    summary = command_summary(sched, args.file)
    summary["config_toml"] = sched.meta["config_toml"]
    if args.json:
        print_json(summary)
        return 0
    print_summary(summary)
    print("configuration it came from:")
    print(sched.meta["config_toml"])
    return 0
