"""`rtctl identify`: fit the model to the actuator at hand (excitation, session, fit, overlay)."""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.host.cli import (
    CommandError,
    add_config_options,
    config_from_args,
    print_json,
    progress_printer,
    set_crash_dir,
)
from rtctl.host.exitcodes import EX_UNAVAILABLE, EX_USAGE


def register(sub) -> None:
    p = sub.add_parser(
        "identify", help="fit the model ([plant], [hysteresis], [actuator]) to the actuator",
        description="Design a safe excitation (decaying sinusoids for the major and minor "
                    "loops, a chirp for the rod, a held-out validation segment), play it "
                    "open loop through the loop, safety and MCAP log against the emulator "
                    "(or a real bus with --realtime/--interface/--channel), fit the model by "
                    "bounded least squares from several starting points, and write "
                    "identified.toml (a TOML overlay for `rtctl design --config`), "
                    "identify.png and identify.json into the session folder. With --log, fit "
                    "an existing session instead.",
        epilog="e.g. rtctl identify --scenario truth.toml --output identified.toml; then "
               "rtctl design --config identified.toml")
    add_config_options(p)
    p.add_argument("--log", metavar="LOG", help="fit this session (folder or controller.mcap) "
                   "instead of recording one")
    p.add_argument("--output", metavar="FILE", help="also write the overlay here")
    p.add_argument("--starts", type=int, default=4, help="starting points (default 4)")
    p.add_argument("--workers", type=int, default=2, help="fit processes (default 2)")
    p.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="where the starts run: local process pool (default) or a dask "
                        "LocalCluster on 127.0.0.1 (optional dependency)")
    p.add_argument("--bootstrap", type=int, default=8,
                   help="bootstrap refits over segments (default 8; 0: none)")
    p.add_argument("--seed", type=int, default=1, help="seed of starting points and bootstrap")
    p.add_argument("--log-dir", dest="log_dir", metavar="DIR",
                   help="where the session folder goes (default log.dir)")
    p.add_argument("--realtime", action="store_true",
                   help="play the excitation in real time (separate processes on a bus)")
    p.add_argument("--interface", help="with --realtime: python-can interface")
    p.add_argument("--channel", help="with --realtime: python-can channel")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rtctl.identify.data import DataError  # here: the command line stays light
    from rtctl.identify.excitation import ExcitationError
    from rtctl.identify.fit import FitError
    from rtctl.identify.run import identify
    from rtctl.sweep.engine import EngineUnavailable
    for name in ("starts", "workers"):
        if getattr(args, name) < 1:
            raise CommandError(f"--{name} = {getattr(args, name)}: must be at least 1",
                               EX_USAGE)
    if args.bootstrap < 0:
        raise CommandError(f"--bootstrap = {args.bootstrap}: must be 0 or more", EX_USAGE)
    if (args.interface or args.channel) and not args.realtime:
        args.realtime = True
    cfg = config_from_args(args)
    root = Path(args.log_dir or cfg.log.dir)
    set_crash_dir(args, root)
    show = progress_printer("identify", quiet=args.quiet)
    try:
        report = identify(cfg, root, log=args.log, starts=args.starts, workers=args.workers,
                          bootstrap=args.bootstrap, seed=args.seed,
                          output=Path(args.output) if args.output else None,
                          realtime=args.realtime, interface=args.interface,
                          channel=args.channel, engine=args.engine, progress=show)
    except EngineUnavailable as e:
        show.done()
        raise CommandError(f"identify: {e}", EX_UNAVAILABLE) from None
    except (DataError, FitError, ExcitationError) as e:
        show.done()
        raise CommandError(f"identify: {e}", e.exit_code) from None
    show.done()
    if args.json:
        print_json(report)
    else:
        print_report(report)
    return 0


def print_report(r: dict) -> None:
    print(f"validation   residual RMS {r['validation_rms_m'] * 1e6:.3f} um = "
          f"{r['validation_rms_percent_of_stroke']:.3f} % of the stroke "
          f"({r['stroke_m'] * 1e6:.1f} um); training {r['training_rms_m'] * 1e6:.3f} um; "
          f"noise {r['sigma_m'] * 1e6:.3f} um")
    print("parameter    estimate     95 % interval (Jacobian)")
    for name, v in r["parameters"].items():
        print(f"  {name:<10} {v['value']:<12.6g} {v['lo']:.6g} … {v['hi']:.6g}")
    print("fixed        " + ", ".join(f"{k} = {v:.6g}" for k, v in r["fixed_values"].items()))
    strong = r["correlation"]["strongest"]
    if strong:
        print("correlated   " + ", ".join(f"{a}-{b} {rho:+.2f}" for a, b, rho in strong))
    print("identifiable combinations (95 %)")
    for name, v in r["combinations"].items():
        print(f"  {name:<18} {v['value']:<12.6g} {v['lo']:.6g} … {v['hi']:.6g}")
    best = min(r["starts"], key=lambda s: s["cost"])
    print(f"fit          {len(r['starts'])} starts, best #{best['index']} ({best['nfev']} "
          f"evaluations); record {r['wall_s']['record']:.1f} s, fit {r['wall_s']['fit']:.1f} s, "
          f"total {r['wall_s']['total']:.1f} s")
    print(f"overlay      {r['overlay']}" + (f"  (and {r['output']})" if r.get("output") else ""))
    print(f"figure       {r['figure']}")
