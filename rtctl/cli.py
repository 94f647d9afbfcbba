"""`rtctl` command line: one subcommand per job; see `rtctl --help`.

Exit codes follow sysexits: 0 ok, 1 failure (e.g. a design that did not converge), 2 usage,
3 lossy recovery (`rtctl log recover`), 65 bad data (schedule or log file), 66 missing input,
69 bus unavailable, 70 internal error, 73 cannot create output, 78 bad configuration.
"""

from __future__ import annotations

import argparse
import sys

from rtctl.commands import (
    can_cmd,
    common,
    compare_cmd,
    config_cmd,
    design_cmd,
    inspect_cmd,
    log_cmd,
    replay_cmd,
    run_cmd,
    schedule_cmd,
    sim_cmd,
    status_cmd,
    sweep_cmd,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rtctl",
        description="Optimal tracking controller for magnetostrictive (Terfenol-D) actuators: "
                    "offline nonlinear design, a fixed-rate LQG loop over CAN, MCAP logs.",
        epilog="Every command takes --config FILE and repeated --set section.key=value "
               "(e.g. --set loop.rate_hz=5000 --set plant_sim.mismatch.kL=1.1).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in (sim_cmd, design_cmd, schedule_cmd, run_cmd, status_cmd, config_cmd,
                   inspect_cmd, log_cmd, replay_cmd, compare_cmd, can_cmd, sweep_cmd):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return common.run_command(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
