"""`rtctl design`: compute the optimal schedule offline and write the schedule file.

What it prints (and `rtctl schedule show`, through `command_summary` and `print_summary`):
one JSON object with the same keys for both layouts (`--json`), or a short text. A time
schedule (version 2, layout "time") holds a series of `steps` cycles; an orbit schedule
(version 3, layout "orbit", `reference.sync = "angle"`) holds one revolution on `n_theta`
angles at the speeds of the band, per axial section, plus the ramp-in and ramp-out by angle
(`rtctl.design.periodic`): its `steps` is null and the keys of `ORBIT_KEYS` say what it
holds; under layout "time" those keys are null.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from pathlib import Path

from rtctl.config import Config, ConfigError
from rtctl.config.checks import check_wire
from rtctl.design.holder import tip_target_m
from rtctl.design.intersample import limit_note
from rtctl.design.nonlinear import ReachError, reach_rate_hz
from rtctl.design.pipeline import KINDS, design_schedule, schedule_summary
from rtctl.design.schedule import Schedule, save_schedule
from rtctl.host.cli import (
    CommandError,
    add_config_options,
    config_from_args,
    print_json,
    progress_printer,
)
from rtctl.host.exitcodes import EX_CANTCREAT

#: Keys of an orbit schedule's summary (null for a time schedule). Angles in rad, times in s.
ORBIT_KEYS = ("rpm", "rpm_band", "speeds", "revolution_s", "samples_per_revolution",
              "n_theta", "grid_step_rad", "sections", "section_z_m", "feed_m_per_rev",
              "z_end_m", "ramp_s", "ramp_step_rad", "ramp_in_points", "ramp_in_rad",
              "ramp_out_points", "ramp_out_rad", "orbit_residual", "speed_check",
              "blend_check", "profile", "profile_hash", "solves", "longest_window_steps")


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
    try:
        sched = design_schedule(cfg, args.kind,
                                progress=lambda i, res, J: show(f"iteration {i}",
                                                                f"residual {res:.3e}",
                                                                f"cost {J:.4e}"))
    except ReachError as e:
        raise ReachError(f"{e}{reach_hint(cfg)}", e.need_N, e.floor_N) from None
    finally:
        show.done()
    save_schedule(sched, out)
    summary = command_summary(sched, out)
    if args.json:
        print_json(summary)
    else:
        print_summary(summary)
    note = limit_note(summary["intersample_check"], cfg.loop.rate_hz,
                      cfg.safety.predicted_error_limit_m)
    if note:
        print(f"rtctl design: warning: {note}", file=sys.stderr)
    return 0


#: Revolutions after the ramp-in over which `reach_hint` checks a rate (the samples drift
#: in phase against the lobes over them; a long part's later revolutions repeat them).
HINT_REVOLUTIONS = 10


def reach_hint(cfg: Config) -> str:
    """"; loop.rate_hz = X reaches it" for a part out of reach at the configured rate
    (`rtctl.design.nonlinear.reach_rate_hz` on the part played by time at the top of the
    speed band, over its ramp-in and HINT_REVOLUTIONS revolutions), with can.fd = true where
    classic CAN cannot carry that rate; "" if no rate up to 4x does."""
    ref = cfg.reference
    top = cfg
    if ref.by_angle:
        top = dataclasses.replace(cfg, reference=dataclasses.replace(
            ref, sync="time", rpm=ref.rpm * (1.0 + ref.rpm_band)))
    span_s = min(ref.duration_s, ref.ramp_s + HINT_REVOLUTIONS * 60.0 / top.reference.rpm)
    rate = reach_rate_hz(top, lambda t: tip_target_m(top, t), span_s)
    if rate is None:
        return ""
    fd = ""
    try:
        check_wire(dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, rate_hz=rate)))
    except ConfigError:
        fd = " with can.fd = true (classic CAN cannot carry it)"
    return f"; loop.rate_hz = {rate:g}{fd} reaches it"


def command_summary(sched: Schedule, path: str | Path) -> dict:
    """`schedule_summary` plus the file (path, size) and the layout's keys: the same keys
    for both layouts (ORBIT_KEYS null for a time schedule, `steps` null for an orbit)."""
    s = schedule_summary(sched)
    s["path"] = str(path)
    s["file_size_bytes"] = os.path.getsize(path)
    s["layout"] = sched.layout
    s["version"] = int(sched.meta["version"])
    s.update(dict.fromkeys(ORBIT_KEYS))
    if sched.layout != "orbit":
        return s
    o = sched.meta["orbit"]
    step = float(o["ramp_step_rad"])
    s.update({
        "steps": None, "rpm": o["rpm"], "rpm_band": o["rpm_band"], "speeds": o["speeds"],
        "revolution_s": o["revolution_s"],
        "samples_per_revolution": o["revolution_s"] * sched.rate_hz,
        "n_theta": o["n_theta"], "grid_step_rad": 2.0 * math.pi / o["n_theta"],
        "sections": o["sections"], "section_z_m": [float(z) for z in sched.section_z_m],
        "feed_m_per_rev": o["feed_m_per_rev"], "z_end_m": o["z_end_m"],
        "ramp_s": o["ramp_s"], "ramp_step_rad": step,
        "ramp_in_points": o["ramp_in_points"], "ramp_in_rad": o["phi_switch_rad"],
        "ramp_out_points": o["ramp_out_points"],
        "ramp_out_rad": (o["ramp_out_points"] - 1) * step,
        "orbit_residual": o["residual"], "speed_check": o.get("speed_check"),
        "blend_check": o.get("blend_check"), "profile": o["profile"],
        "profile_hash": o["profile_hash"], "solves": o["solves"],
        "longest_window_steps": o["longest_window_steps"],
    })
    return s


def _size(n_bytes: int) -> str:
    return f"{n_bytes / 1e6:.2f} MB" if n_bytes >= 1e5 else f"{n_bytes / 1e3:.1f} kB"


def _nm(x_m: float) -> str:
    return f"{x_m * 1e9:.3g} nm"


def print_summary(s: dict) -> None:
    """The text form of `command_summary` (SI inside; um, nm, MB for reading)."""
    print(f"schedule      {s.get('path', '')}  ({s['kind']}, layout {s['layout']} v"
          f"{s['version']}, hash {s['content_hash'][:12]}, {_size(s['file_size_bytes'])})")
    print(f"scenario      {s['scenario']}")
    if s["layout"] == "orbit":
        print(f"solve         {s['solves']} windows (longest {s['longest_window_steps']} "
              f"steps), at most {s['iterations']} iterations, residual {s['residual']:.2e}, "
              f"{s['solve_s']:.2f} s")
        _print_orbit(s)
    else:
        print(f"solve         {s['iterations']} iterations, residual {s['residual']:.2e}, "
              f"{s['solve_s']:.2f} s")
        print(f"steps         {s['steps']} at {s['rate_hz']:.0f} Hz, hold {s['hold']}")
    print(f"design error  RMS {s['design_rms_error_m'] * 1e6:.4f} um, "
          f"max {s['design_max_error_m'] * 1e6:.4f} um (design model"
          f"{', nominal orbit' if s['layout'] == 'orbit' else ''})")
    c = s.get("intersample_check")
    if c:
        print(f"between       tip RMS {c['tip_rms_m'] * 1e6:.4f} um, max "
              f"{c['tip_max_m'] * 1e6:.4f} um (at the samples {c['at_samples_rms_m'] * 1e6:.4f}"
              f" um) {c['window']}: the design model refined to {c['substeps']} points a period")
    else:
        print("between       no intersample check (designed before rtctl had it)")
    print(f"peaks         field {s['peak_field_A_per_m']:.0f} A/m, "
          f"current {s['peak_current_A']:.3f} A")


def _print_orbit(s: dict) -> None:
    speeds = ", ".join(f"{x:.6g}" for x in s["speeds"])
    print(f"orbit         {s['n_theta']} angles a revolution (step "
          f"{math.degrees(s['grid_step_rad']):.4g} deg), {s['samples_per_revolution']:.4g} "
          f"samples a revolution at {s['rate_hz']:.0f} Hz, hold {s['hold']}")
    print(f"speeds        {s['rpm']:g} rpm x ({speeds}): band +-{s['rpm_band'] * 100:g} %")
    z = ", ".join(f"{x:g}" for x in s["section_z_m"])
    print(f"sections      {s['sections']} at z {z} m, feed {s['feed_m_per_rev']:g} m/rev, "
          f"part ends at z {s['z_end_m']:.6g} m; profile {s['profile']} "
          f"(hash {s['profile_hash'][:12]})")
    print(f"ramps         {s['ramp_s']:g} s each; ramp-in {s['ramp_in_points']} points to "
          f"{s['ramp_in_rad']:.4g} rad ({s['ramp_in_rad'] / (2 * math.pi):.3g} rev), "
          f"ramp-out {s['ramp_out_points']} points over {s['ramp_out_rad']:.4g} rad, step "
          f"{s['ramp_step_rad']:.3g} rad")
    r = s["orbit_residual"]
    print(f"repeat        field {r['field_A_per_m']:.3g} A/m ({r['field_rel']:.2e} of peak), "
          f"tip {_nm(r['tip_m'])}, magnetization {r['magnetization_A_per_m']:.3g} A/m, "
          f"states {r['state_rel']:.2e} (revolution against its repeat)")
    c = s["speed_check"]
    if c is None:
        print("speed check   none (reference.rpm_band = 0: one speed)")
    else:
        out = (f", ramp-out {c['ramp_out_field_max_A_per_m']:.3g}"
               if "ramp_out_field_max_A_per_m" in c else "")
        print(f"speed check   at {c['speed_ratio']:.6g} x: field max orbit "
              f"{c['orbit_field_max_A_per_m']:.3g}, ramp-in "
              f"{c['ramp_in_field_max_A_per_m']:.3g}{out} A/m; played tip RMS "
              f"{_nm(c['played_tip_rms_m'])}, max {_nm(c['played_tip_max_m'])} (direct design "
              f"{_nm(c['design_tip_rms_m'])})")
    b = s["blend_check"]
    if b is not None:
        k0, k1 = b["sections"]
        print(f"blend check   half-way between sections {k0 + 1} and {k1 + 1} (profiles "
              f"{b['profile_difference_max_m'] * 1e6:.3g} um apart): field max "
              f"{b['field_max_A_per_m']:.3g} A/m; played tip RMS {_nm(b['played_tip_rms_m'])}, "
              f"max {_nm(b['played_tip_max_m'])} (direct design "
              f"{_nm(b['design_tip_rms_m'])})")
