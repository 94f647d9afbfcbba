"""`rtctl status|start|stop|clear|arm`: talk to a running daemon over its UNIX socket."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rtctl.host.cli import CommandError
from rtctl.host.exitcodes import EX_UNAVAILABLE
from rtctl.runtime.control_socket import default_socket_path, send_command

_HELP = {"status": "show the daemon's state, cycles, overruns, lateness, last fault, log",
         "start": "start playing the schedule (ARMED -> RUNNING)",
         "stop": "ramp to zero and stop (RUNNING -> DONE)",
         "clear": "clear a latched fault (FAULT -> IDLE; re-arms once the cause is gone)",
         "arm": "re-arm after DONE (DONE -> IDLE -> ARMED)"}


def register(sub) -> None:
    for name, text in _HELP.items():
        p = sub.add_parser(name, help=text, description=text)
        p.add_argument("--socket", metavar="PATH", help="daemon control socket")
        p.add_argument("--json", action="store_true", help="print the raw JSON reply")
        p.set_defaults(func=run, control=name)


def run(args: argparse.Namespace) -> int:
    path = Path(args.socket) if args.socket else default_socket_path()
    try:
        reply = send_command(path, args.control)
    except (OSError, json.JSONDecodeError) as e:
        raise CommandError(f"no rtctl daemon answering on {path} ({e}); is `rtctl run` "
                           f"running?", EX_UNAVAILABLE) from None
    if args.json:
        print(json.dumps(reply, indent=2))
        return 0 if reply.get("ok") else 1
    if not reply.get("ok"):
        raise CommandError(reply.get("error", "request refused"))
    s = reply["status"]
    lat = s["lateness_us"]
    print(f"state {s['state']}  cycles {s['cycles']}  overruns {s['overruns']}  "
          f"dropped {s['dropped_records']}")
    print(f"lateness p50 {lat['p50']:.1f} us  p99 {lat['p99']:.1f} us  max {lat['max']:.1f} us")
    print(f"current {s['current_A']:.4f} A  faults {s['faults']:#x}  last fault "
          f"{s['last_fault'] or '-'}")
    print(f"log {s.get('log', '-')}")
    if s.get("recorder_error"):
        print(f"recorder error: {s['recorder_error']} (the loop runs on; records are being "
              f"discarded)")
    return 0
