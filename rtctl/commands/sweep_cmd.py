"""`rtctl sweep`: many lockstep sessions over drawn parameters; the error's distribution."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rtctl.config import CONTROLLERS
from rtctl.host.cli import (
    CommandError,
    add_config_options,
    config_from_args,
    config_sets,
    print_json,
)
from rtctl.host.exitcodes import EX_FAIL, EX_UNAVAILABLE
from rtctl.sweep.engine import ENGINES, EngineUnavailable, make_engine
from rtctl.sweep.spec import parse_vary


def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="robustness sweep: N sessions with parameters drawn over ranges",
        description="Draw N configurations uniformly over the --vary ranges (seeded), run one "
                    "lockstep session each on a process pool (or Dask), and report the "
                    "distribution of the truth tracking error (median, 95th percentile, "
                    "worst) and which parameters drive it (Spearman rank correlation and a "
                    "linear fit per parameter). Writes sweep.json and a PNG.",
        epilog="e.g. rtctl sweep --vary plant_sim.mismatch.kL=0.9:1.1 "
               "--vary plant_sim.mismatch.chi_m=0.9:1.1 --samples 32 --workers 2")
    add_config_options(p)
    p.add_argument("--vary", action="append", default=[], metavar="KEY=LO:HI",
                   help="a numeric key and its range (repeatable), e.g. "
                        "plant_sim.mismatch.kL=0.9:1.1")
    p.add_argument("--samples", type=int, default=16, metavar="N", help="sessions (default 16)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="K",
                   help="parallel workers (default: the CPU count)")
    p.add_argument("--controller", choices=CONTROLLERS, default="nonlinear-lqg")
    p.add_argument("--engine", choices=ENGINES, default="local",
                   help="local process pool (default) or dask (optional dependency)")
    p.add_argument("--address", metavar="URL",
                   help="Dask scheduler address (default: a LocalCluster on 127.0.0.1)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="profile duration in seconds (sets reference.duration_s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    p.add_argument("--log", metavar="DIR", help="log folder (default log.dir); the sessions go "
                   "into a new sweep folder inside, schedules into DIR/.cache")
    p.add_argument("--plot", metavar="PNG", help="figure path (default: in the sweep folder)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def _progress(quiet: bool):
    def show(done: int, total: int, row: dict) -> None:
        if quiet:
            return
        params = " ".join(f"{k.split('.')[-1]}={v:.4g}" for k, v in row["params"].items())
        if row["status"] == "ran":
            what = (f"RMS {row['truth_rms_error_m'] * 1e6:.3f} um, max "
                    f"{row['truth_max_error_m'] * 1e6:.3f} um, {row['final_state']}")
        else:
            what = f"{row['status']}: {row.get('reason', '')}"
        print(f"sweep: [{done}/{total}] sample {row['index']} ({params}): {what}",
              file=sys.stderr, flush=True)
    return show


def run(args: argparse.Namespace) -> int:
    from rtctl.sweep.run import SweepSpec, prepare, run_sweep  # loads the sessions: here only
    extra = [] if args.duration is None else [f"reference.duration_s={args.duration}"]
    sets = config_sets(args, extra)       # --scenario (plant_sim.scenario), --set, --duration
    cfg = config_from_args(args, extra)
    if args.workers < 1:
        raise CommandError("--workers must be >= 1", 2)
    spec = SweepSpec(args.config, tuple(sets), tuple(parse_vary(v) for v in args.vary),
                     args.samples, args.controller, args.seed, str(args.log or cfg.log.dir),
                     args.plot, {"workers": args.workers})
    prepare(spec)              # invalid ranges or drawn configurations: exit 78 before work
    try:
        engine = make_engine(args.engine, min(args.workers, args.samples), args.address)
    except EngineUnavailable as e:
        raise CommandError(str(e), EX_UNAVAILABLE) from None
    except ValueError as e:
        raise CommandError(str(e), 2) from None
    with engine:
        result = run_sweep(spec, engine, _progress(args.quiet))
    if args.json:
        print_json(result)
    else:
        print_summary(result)
    return EX_FAIL if result["summary"]["errors"] else 0


def _um(v) -> str:
    return "-" if v is None else f"{v * 1e6:.3f}"


def print_summary(res: dict) -> None:
    s = res["summary"]
    print(f"sweep        {res['samples']} samples of {res['controller']} on {res['engine']} "
          f"(seed {res['seed']}), {s['ran']} ran, {len(s['refused'])} refused, "
          f"{len(s['errors'])} errors, {len(s['faulted'])} ended in FAULT")
    for name in ("rms", "max"):
        d = s[name]
        if d is None:
            continue
        worst = ", ".join(f"{k}={v:.4g}" for k, v in d["worst_params"].items())
        print(f"truth {name:<6} median {_um(d['median_m'])} um, p95 {_um(d['p95_m'])} um, "
              f"worst {_um(d['worst_m'])} um (sample {d['worst_index']}: {worst})")
    for d in s["drivers"]:
        if d["spearman_rho"] is None:
            print(f"driver       {d['key']}: too few samples or no variation")
            continue
        dev = ("" if d["spearman_rho_deviation"] is None else
               f", vs |p - {d['nominal']:g}| {d['spearman_rho_deviation']:+.2f} "
               f"(p {d['p_value_deviation']:.2g})")
        print(f"driver       {d['key']}: Spearman rho {d['spearman_rho']:+.2f} "
              f"(p {d['p_value']:.2g}){dev}; linear fit {_um(d['effect_over_range_m'])} um "
              f"over the range")
    if s["faulted"]:
        print("note         FAULTed samples' errors cover the time before the fault only: "
              + ", ".join(str(i) for i in s["faulted"]))
    print(f"output       {Path(res['log_dir']) / 'sweep.json'}  (figure {res['plot']}, "
          f"{res['wall_s']:.1f} s)")
