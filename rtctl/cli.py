"""`rtctl` command line: one subcommand per job; see `rtctl --help`.

Exit codes follow sysexits (`rtctl.host.exitcodes`): 0 ok, 1 failure (e.g. a sweep with failed
samples), 2 usage, 3 lossy recovery (`rtctl log recover`), 64 bad option value, 65 bad data
(schedule, learned table or log file), 66 missing input, 69 bus unavailable, 70 internal error
(one line names it and the file holding its traceback; `rtctl --debug` prints the traceback),
73 cannot create output, 74 incomplete output, 78 bad configuration (also a configuration for
which no design exists: the nonlinear solve does not converge, no stabilizing gains, a schedule
beyond the current limit — the message names the keys), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys

from rtctl.commands import (
    can_cmd,
    compare_cmd,
    config_cmd,
    design_cmd,
    identify_cmd,
    inspect_cmd,
    log_cmd,
    replay_cmd,
    run_cmd,
    schedule_cmd,
    sim_cmd,
    status_cmd,
    sweep_cmd,
)
from rtctl.config import ConfigError
from rtctl.design.nonlinear import DesignError
from rtctl.design.schedule import ScheduleError
from rtctl.host.cli import UserError, add_debug_option, run_command
from rtctl.host.exitcodes import EX_CONFIG, EX_DATAERR

#: The errors that are the user's to fix (anything else is internal: exit 70).
USER_ERRORS = (UserError(ConfigError, "configuration error", EX_CONFIG),
               UserError(ScheduleError, "schedule error", EX_DATAERR),
               UserError(DesignError, "design failed", EX_CONFIG))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rtctl",
        description="Optimal tracking controller for magnetostrictive (Terfenol-D) actuators: "
                    "offline nonlinear design, a fixed-rate LQG loop over CAN, MCAP logs.",
        epilog="Every command that reads a configuration takes --scenario NAME|FILE (built in: "
               "default, shop-floor), --config FILE and repeated --set section.key=value "
               "(e.g. --set loop.rate_hz=5000 --set plant_sim.mismatch.kL=1.1), applied in "
               "that order over the defaults.")
    add_debug_option(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in (sim_cmd, design_cmd, schedule_cmd, run_cmd, status_cmd, config_cmd,
                   inspect_cmd, log_cmd, replay_cmd, compare_cmd, can_cmd, sweep_cmd,
                   identify_cmd):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_command(args.func, args, "rtctl", USER_ERRORS)


if __name__ == "__main__":
    sys.exit(main())
