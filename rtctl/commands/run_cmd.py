"""`rtctl run`: the realtime loop daemon."""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.config import CONTROLLERS
from rtctl.host.cli import CommandError, add_config_options, config_from_args, set_crash_dir
from rtctl.host.exitcodes import EX_USAGE
from rtctl.recording.live import parse_rerun_spec


def register(sub) -> None:
    p = sub.add_parser(
        "run", help="run the fixed-rate LQG loop on a CAN bus (daemon)",
        description="Play a schedule with perturbation LQG feedback at loop.rate_hz over CAN, "
                    "recording every cycle to MCAP. States: IDLE -> ARMED (sensor frames and "
                    "amplifier heartbeat seen) -> RUNNING (--autostart, Control frame or "
                    "`rtctl start`) -> DONE; FAULT latched until cleared. SIGTERM/SIGINT ramp "
                    "the current to zero, disable the amplifier and finish the log (exit 0).")
    add_config_options(p)
    p.add_argument("--schedule", required=True, metavar="FILE",
                   help="schedule file from `rtctl design` on the same configuration")
    p.add_argument("--interface", help="python-can interface (default can.interface)")
    p.add_argument("--channel", help="python-can channel (default can.channel)")
    p.add_argument("--log", metavar="DIR", help="log folder (default log.dir)")
    p.add_argument("--rerun", default="", metavar="SPEC",
                   help="live view from the recorder process: spawn | save:PATH | "
                        "connect:URL (e.g. connect:rerun+http://127.0.0.1:9876/proxy)")
    p.add_argument("--autostart", action="store_true", help="start playing once ARMED")
    p.add_argument("--check", action="store_true",
                   help="validate configuration, schedule and bus, energize nothing, exit")
    p.add_argument("--controller", choices=CONTROLLERS, default="nonlinear-lqg",
                   help="feedback on (…-lqg) or schedule alone (…-open / linear-lq)")
    p.add_argument("--socket", metavar="PATH", help="control socket (default "
                   "$XDG_RUNTIME_DIR/rtctl/control.sock or /tmp/rtctl-$UID/control.sock)")
    p.add_argument("--capture", metavar="FILE.log",
                   help="also capture all CAN traffic in candump format (play it back with "
                        "`rtctl can play`)")
    p.add_argument("--max-seconds", type=float, metavar="S",
                   help="stop by itself after S seconds (tests, soak runs)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rtctl.runtime.daemon import DaemonError, RunOptions, run_daemon  # only this command
    cfg = config_from_args(args)
    try:
        parse_rerun_spec(args.rerun)
    except ValueError as e:
        raise CommandError(f"--rerun: {e}", EX_USAGE) from None
    set_crash_dir(args, args.log or cfg.log.dir)
    opt = RunOptions(args.schedule, args.interface, args.channel, args.log, args.rerun,
                     args.autostart, args.check, args.controller,
                     Path(args.socket) if args.socket else None, args.max_seconds,
                     args.capture)
    try:
        return run_daemon(cfg, opt)
    except DaemonError as e:
        raise CommandError(str(e), e.exit_code) from None
