"""`rtctl config show`: print the effective configuration as TOML."""

from __future__ import annotations

import argparse

from rtctl.config import config_to_toml
from rtctl.host.cli import add_config_options, config_from_args


def register(sub) -> None:
    p = sub.add_parser("config", help="show the effective configuration")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = csub.add_parser("show", help="print the effective configuration as TOML "
                           "(defaults <- --scenario <- --config <- --set)")
    add_config_options(show)
    show.set_defaults(func=run_show)


def run_show(args: argparse.Namespace) -> int:
    print(config_to_toml(config_from_args(args)), end="")
    return 0
