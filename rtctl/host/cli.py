"""Command-line pieces shared by `rtctl` and `plant-sim`: configuration options, running a
subcommand with errors mapped to one line and an exit code, progress and JSON output.

`run_command` knows no error type of either program: the caller passes the errors that are
the user's (`UserErrors`: exception type, what to call it, exit code). Anything else that
escapes a command is a bug: exit 70 (EX_SOFTWARE) with one line saying what failed and where
the full traceback was written: the folder the command registered with `set_crash_dir` (its
log folder), else the system temporary folder; with `--debug` the traceback goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from rtctl.config import Config, load_config
from rtctl.config.scenario import ScenarioNotFound
from rtctl.host.exitcodes import EX_FAIL, EX_INTERRUPTED, EX_NOINPUT, EX_OK, EX_SOFTWARE


class CommandError(RuntimeError):
    """A failure the user can act on: message plus exit code."""

    def __init__(self, message: str, exit_code: int = EX_FAIL) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass(frozen=True)
class UserError:
    """An exception type that is the user's to fix: printed as `<prog>: <label>: <message>`
    (no label: `<prog>: <message>`) and exiting `exit_code`."""

    kind: type[BaseException]
    label: str
    exit_code: int


#: Always known: a command's own `CommandError` carries its exit code.
COMMAND_ERROR = UserError(CommandError, "", EX_FAIL)
_FOREIGN = {"site-packages", "dist-packages", ".venv"}   # installed code, not the project's


def add_debug_option(p: argparse.ArgumentParser) -> None:
    """The global --debug option (before the subcommand: `rtctl --debug sim`)."""
    p.add_argument("--debug", action="store_true",
                   help="on an internal error, print the full traceback to stderr (instead "
                        "of writing it to a file)")


def add_config_options(p: argparse.ArgumentParser) -> None:
    """--scenario NAME|PATH, --config FILE and repeated --set section.key=value (layered in
    that order over the built-in defaults; see rtctl.config.scenario)."""
    p.add_argument("--scenario", metavar="NAME|PATH",
                   help="the world the session runs in, applied before --config and --set: "
                        "a built-in scenario (default, shop-floor) or a scenario TOML file "
                        "(sets plant_sim.scenario)")
    p.add_argument("--config", metavar="FILE", help="TOML configuration file (defaults: the "
                   "built-in machining scenario)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key, e.g. --set loop.rate_hz=5000 (repeatable; values "
                        "are TOML: numbers, true/false, \"strings\", [lists]; a bare word is a "
                        "string)")


def config_sets(args: argparse.Namespace, extra: Sequence[str] = (),
                options: Sequence[str] = ()) -> list[str]:
    """The command's overrides in the order they apply: `--scenario` (as plant_sim.scenario:
    a --set of that key wins), `options` (a command's options that --set may override), the
    --set items, then `extra` (a command's options that override --set)."""
    scenario = getattr(args, "scenario", None)
    head = [f"plant_sim.scenario={json.dumps(scenario)}"] if scenario is not None else []
    return [*head, *options, *args.sets, *extra]


def config_from_args(args: argparse.Namespace, extra: Sequence[str] = (),
                     options: Sequence[str] = ()) -> Config:
    """Defaults <- scenario <- --config <- `options` <- --set <- `extra` (see `config_sets`),
    validated. A scenario file that does not exist is exit 66 (EX_NOINPUT); anything invalid
    is ConfigError (exit 78)."""
    try:
        return load_config(args.config, config_sets(args, extra, options))
    except ScenarioNotFound as e:
        raise CommandError(f"configuration error: {e}", EX_NOINPUT) from None


def set_crash_dir(args: argparse.Namespace, folder: str | Path) -> None:
    """Register the command's session or log folder: an internal error's traceback goes
    there (when it can be written there)."""
    args.crash_dir = Path(folder)


def run_command(func: Callable[[argparse.Namespace], int], args: argparse.Namespace,
                prog: str = "rtctl", known: Sequence[UserError] = ()) -> int:
    """Run a subcommand: its return value, or the exit code of what it raised.

    `known` errors (and `CommandError`) print one line and exit with their code; SIGINT
    exits 130; a closed stdout (`rtctl inspect --json LOG | head`) exits 0; anything else is
    an internal error (exit 70, see the module docstring).
    """
    try:
        return int(func(args) or EX_OK)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EX_INTERRUPTED
    except BrokenPipeError:
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EX_OK
    except Exception as e:  # noqa: BLE001 - every escape becomes one line and an exit code
        for entry in (*known, COMMAND_ERROR):
            if isinstance(e, entry.kind):
                label = f"{entry.label}: " if entry.label else ""
                print(f"{prog}: {label}{e}", file=sys.stderr)
                return e.exit_code if isinstance(e, CommandError) else entry.exit_code
        return report_internal_error(e, prog, getattr(args, "crash_dir", None),
                                     debug=bool(getattr(args, "debug", False)))


def report_internal_error(e: BaseException, prog: str, crash_dir: Path | None, *,
                          debug: bool = False) -> int:
    """One line on stderr naming the error, where it was raised and where its traceback is;
    the traceback into a file in `crash_dir` (else the temporary folder), or to stderr with
    `debug`. Returns EX_SOFTWARE."""
    text = "".join(traceback.format_exception(type(e), e, e.__traceback__))
    what = f"{prog}: internal error: {type(e).__name__}: {e} (in {raised_where(e)})"
    if debug:
        sys.stderr.write(text)
        print(f"{what}; traceback above", file=sys.stderr)
        return EX_SOFTWARE
    path = _write_traceback(text, prog, crash_dir)
    where = f"full traceback in {path}" if path else "traceback follows"
    print(f"{what}; {where}", file=sys.stderr)
    if path is None:
        sys.stderr.write(text)
    return EX_SOFTWARE


def raised_where(e: BaseException) -> str:
    """`file:line in function` of the innermost frame of this project that `e` passed
    through (file relative to the project root; the innermost frame if none is ours)."""
    frames = traceback.extract_tb(e.__traceback__)
    if not frames:
        return "unknown place"
    root = Path(__file__).resolve().parents[2]
    ours = []
    for f in frames:
        try:
            rel = Path(f.filename).resolve().relative_to(root)
        except (ValueError, OSError):
            continue
        if not _FOREIGN.intersection(rel.parts):
            ours.append((rel, f))
    rel, f = ours[-1] if ours else (Path(frames[-1].filename), frames[-1])
    return f"{rel}:{f.lineno} in {f.name}"


def _write_traceback(text: str, prog: str, crash_dir: Path | None) -> Path | None:
    """The traceback into `<folder>/<prog>-crash-<UTC stamp>-<pid>.txt`: `crash_dir` first,
    the temporary folder second; None if neither can be written."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    name = f"{prog}-crash-{stamp}-{os.getpid()}.txt"
    folders = ([crash_dir] if crash_dir is not None else []) + [Path(tempfile.gettempdir())]
    for folder in folders:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / name
            path.write_text(text)
            return path
        except OSError:
            continue
    return None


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
