"""Shared CLI pieces: config options, error-to-exit-code mapping, progress and JSON output."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable

from rtctl.config import Config, ConfigError, load_config
from rtctl.design.nonlinear import DesignError
from rtctl.design.schedule import ScheduleError

EX_OK, EX_FAIL, EX_DATAERR, EX_NOINPUT, EX_UNAVAILABLE = 0, 1, 65, 66, 69
EX_SOFTWARE, EX_CANTCREAT, EX_CONFIG = 70, 73, 78


class CommandError(RuntimeError):
    """A failure the user can act on: message plus exit code."""

    def __init__(self, message: str, exit_code: int = EX_FAIL) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def add_config_options(p: argparse.ArgumentParser) -> None:
    """--config FILE and repeated --set section.key=value."""
    p.add_argument("--config", metavar="FILE", help="TOML configuration file (defaults: the "
                   "built-in machining scenario)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key, e.g. --set loop.rate_hz=5000 (repeatable; values "
                        "are TOML: numbers, true/false, \"strings\", [lists]; a bare word is a "
                        "string)")


def config_from_args(args: argparse.Namespace) -> Config:
    return load_config(args.config, args.sets)


def run_command(func: Callable[[argparse.Namespace], int], args: argparse.Namespace,
                prog: str = "rtctl") -> int:
    """Run a subcommand, mapping known errors to a one-line message and an exit code
    (shared by `rtctl` and `plant-sim`; `prog` starts the message)."""
    try:
        return int(func(args) or 0)
    except ConfigError as e:
        print(f"{prog}: configuration error: {e}", file=sys.stderr)
        return EX_CONFIG
    except ScheduleError as e:
        print(f"{prog}: schedule error: {e}", file=sys.stderr)
        return EX_DATAERR
    except DesignError as e:
        print(f"{prog}: design failed: {e}", file=sys.stderr)
        return EX_FAIL
    except CommandError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:              # e.g. `rtctl inspect --json LOG | head`
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0


def print_json(obj) -> None:
    print(json.dumps(obj, indent=2, sort_keys=True, default=_json_default))


def _json_default(o):
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def progress_printer(label: str, quiet: bool = False) -> Callable[..., None]:
    """A progress callback writing one updating line to stderr (if it is a terminal)."""
    tty = sys.stderr.isatty()

    def show(*values) -> None:
        if quiet:
            return
        text = f"{label}: " + "  ".join(str(v) for v in values)
        if tty:
            sys.stderr.write("\r" + text[:120].ljust(120))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()
    show.done = lambda: (sys.stderr.write("\n") if tty and not quiet else None)
    return show
