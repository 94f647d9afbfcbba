"""`rtctl can play FILE`: put a captured run's traffic back onto a bus."""

from __future__ import annotations

import argparse

import can

from rtctl.host.cli import CommandError
from rtctl.host.exitcodes import EX_DATAERR, EX_NOINPUT, EX_UNAVAILABLE
from rtctl.host.netns import bus_options


def register(sub) -> None:
    p = sub.add_parser("can", help="CAN capture tools")
    csub = p.add_subparsers(dest="can_command", metavar="ACTION", required=True)
    play = csub.add_parser("play", help="play a candump-format capture onto a bus",
                           description="Send every frame of a capture (from `rtctl run "
                                       "--capture`, or candump -L) onto a bus, with the "
                                       "original timing unless --fast.")
    play.add_argument("file", metavar="FILE")
    play.add_argument("--interface", required=True, help="python-can interface")
    play.add_argument("--channel", required=True, help="python-can channel")
    play.add_argument("--fast", action="store_true", help="as fast as possible")
    play.set_defaults(func=run_play)


def run_play(args: argparse.Namespace) -> int:
    from rtctl.runtime.capture import play_capture
    try:
        bus = can.Bus(interface=args.interface, channel=args.channel,
                      **bus_options(args.interface, args.channel))  # udp_multicast: netns
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise CommandError(f"CAN bus {args.interface}:{args.channel} unavailable: {e}",
                           EX_UNAVAILABLE) from None
    try:
        n = play_capture(args.file, bus, realtime=not args.fast)
    except FileNotFoundError as e:
        raise CommandError(str(e), EX_NOINPUT) from None
    except (ValueError, IndexError) as e:
        raise CommandError(f"{args.file}: not a candump-format capture ({e})",
                           EX_DATAERR) from None
    finally:
        bus.shutdown()
    print(f"played {n} frames from {args.file} onto {args.interface}:{args.channel}")
    return 0
