"""`rtctl design`: compute the optimal schedule offline and write the schedule file."""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.design.pipeline import KINDS, design_schedule, schedule_summary
from rtctl.design.schedule import save_schedule
from rtctl.host.cli import (
    CommandError,
    add_config_options,
    config_from_args,
    print_json,
    progress_printer,
)
from rtctl.host.exitcodes import EX_CANTCREAT


def register(sub) -> None:
    p = sub.add_parser(
        "design", help="compute the optimal schedule and LQG gains offline",
        description="Solve the nonlinear optimal tracking problem (Eqs. 37-46) on the design "
                    "model, design the perturbation LQG (Eqs. 47-57) and write a schedule "
                    "file. Prints a summary (or one JSON object with --json).")
    add_config_options(p)
    p.add_argument("--out", required=True, metavar="FILE", help="schedule file to write "
                   "(exactly this path)")
    p.add_argument("--kind", choices=KINDS, default="nonlinear",
                   help="nonlinear (default: hysteresis and the configured force law) or "
                        "linear (the paper's linear LQ design, Eqs. 31-36)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    out = Path(args.out)
    if not out.parent.exists():
        raise CommandError(f"--out {out}: folder {out.parent} does not exist", EX_CANTCREAT)
    show = progress_printer("design", quiet=args.quiet)
    sched = design_schedule(cfg, args.kind,
                            progress=lambda i, res, J: show(f"iteration {i}",
                                                            f"residual {res:.3e}",
                                                            f"cost {J:.4e}"))
    show.done()
    save_schedule(sched, out)
    summary = schedule_summary(sched)
    summary["path"] = str(out)
    if args.json:
        print_json(summary)
    else:
        print_summary(summary)
    return 0


def print_summary(s: dict) -> None:
    print(f"schedule      {s.get('path', '')}  ({s['kind']}, hash {s['content_hash'][:12]})")
    print(f"scenario      {s['scenario']}")
    print(f"solve         {s['iterations']} iterations, residual {s['residual']:.2e}, "
          f"{s['solve_s']:.2f} s")
    print(f"steps         {s['steps']} at {s['rate_hz']:.0f} Hz, hold {s['hold']}")
    print(f"design error  RMS {s['design_rms_error_m'] * 1e6:.4f} um, "
          f"max {s['design_max_error_m'] * 1e6:.4f} um (design model)")
    print(f"peaks         field {s['peak_field_A_per_m']:.0f} A/m, "
          f"current {s['peak_current_A']:.3f} A")
