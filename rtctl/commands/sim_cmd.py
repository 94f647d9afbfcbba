"""`rtctl sim`: a whole simulated session against the emulator, with report and figure."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from rtctl.config import CONTROLLERS
from rtctl.host.cli import (
    CommandError,
    add_config_options,
    config_from_args,
    print_json,
    progress_printer,
    set_crash_dir,
)
from rtctl.host.exitcodes import EX_CONFIG, EX_FAIL, EX_USAGE
from rtctl.recording.live import parse_rerun_spec

COMPARE = ("nonlinear-lqg", "nonlinear-open", "linear-lq", "nonlinear-lqg-learning")
#: With reference.sync = "angle" the comparison also plays the schedule by time.
COMPARE_ANGLE = (*COMPARE, "nonlinear-lqg-time")
#: What --controller takes: the loop's controllers and the time-played variant.
SIM_CONTROLLERS = (*CONTROLLERS, "nonlinear-lqg-time")
#: The compare table's settled column: the worst revolution RMS from this revolution on (the
#: learning has had its passes by then; 1-based, as users count revolutions).
SETTLED_REVOLUTION = 20


def register(sub) -> None:
    p = sub.add_parser(
        "sim", help="run a simulated session: controller and emulator on one bus",
        description="Design the schedule (or reuse the cached one for this configuration), "
                    "run the loop against the plant emulator in lockstep (deterministic, "
                    "faster than real time), write controller.mcap, truth.mcap, report.json "
                    "and report.png into a new folder under the log folder, print a report. "
                    "Exits 0 once the session ran, whatever its final state (a session that "
                    "ends in FAULT says so on stderr, with its first fault and its logs), 78 "
                    "for a configuration refused before it; with --strict, 1 when a session "
                    "did not end DONE.")
    add_config_options(p)
    p.add_argument("--duration", type=float, metavar="S",
                   help="profile duration in seconds (sets reference.duration_s)")
    p.add_argument("--controller", choices=SIM_CONTROLLERS, default="nonlinear-lqg",
                   help="nonlinear-lqg (default), nonlinear-open (schedule alone), "
                        "linear-lq (the paper's linear design, Eqs. 31-36), "
                        "nonlinear-lqg-learning (plus repetitive control across revolutions), "
                        "nonlinear-lqg-time (the schedule played by time even with "
                        "reference.sync = \"angle\": what synchronisation buys)")
    p.add_argument("--compare", action="store_true",
                   help=f"run {', '.join(COMPARE)} on this configuration (with "
                        f"reference.sync = \"angle\" also nonlinear-lqg-time), print one table")
    p.add_argument("--log", metavar="DIR", help="log folder (default log.dir)")
    p.add_argument("--rerun", default="", metavar="SPEC",
                   help="live view: spawn | save:PATH | connect:URL")
    p.add_argument("--realtime", action="store_true",
                   help="run controller and emulator as separate processes in real time on "
                        "SocketCAN vcan0 where it exists, else udp_multicast in a private "
                        "network namespace, else python-can-remote on 127.0.0.1")
    p.add_argument("--interface", help="with --realtime: python-can interface to use")
    p.add_argument("--channel", help="with --realtime: python-can channel to use")
    p.add_argument("--find-latency", action="store_true",
                   help="do not assume design.delay_s and design.sensor_delay_s: find them "
                        "first with a short open-loop probe session (the sample ages the "
                        "loop measures, and the shift of the response against the "
                        "reference), then design and run the session for what was found "
                        "(free-running buses: with can.sync = true both are fixed and set "
                        "from the rate)")
    p.add_argument("--strict", action="store_true",
                   help="exit 1 when the session (with --compare: any session) does not end "
                        "DONE, e.g. for a script or a CI job")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rtctl.design.intersample import limit_note
    from rtctl.runtime.safety import lookahead_note
    from rtctl.sim.latency_probe import LatencyProbeError
    from rtctl.sim.realtime import RealtimeError  # here, not at import: the other
    from rtctl.sim.run import simulate, simulate_realtime  # commands never load the emulator
    extra = [] if args.duration is None else [f"reference.duration_s={args.duration}"]
    cfg = config_from_args(args, extra)
    root = Path(args.log or cfg.log.dir)
    try:
        parse_rerun_spec(args.rerun)
    except ValueError as e:
        raise CommandError(f"--rerun: {e}", EX_USAGE) from None
    set_crash_dir(args, root)
    show = progress_printer("sim", quiet=args.quiet)
    from rtctl.runtime.compiled import UNAVAILABLE
    core_note = UNAVAILABLE if cfg.reference.by_angle else ""
    for note in (conversion_note(cfg), hold_note(cfg), lookahead_note(cfg, emulated=True),
                 core_note):
        if note:
            print(f"rtctl sim: note: {note}", file=sys.stderr)
    compare = COMPARE_ANGLE if cfg.reference.by_angle else COMPARE
    names = compare if args.compare else (args.controller,)
    reports = {}
    for name in names:
        if args.realtime:
            try:
                reports[name] = simulate_realtime(cfg, name, root, interface=args.interface,
                                                  channel=args.channel,
                                                  find_latency=args.find_latency,
                                                  progress=lambda text, n=name: show(n, text))
            except RealtimeError as e:
                raise CommandError(str(e), e.exit_code) from None
            except LatencyProbeError as e:
                raise CommandError(str(e), EX_CONFIG) from None
            continue
        try:
            reports[name] = simulate(cfg, name, root, rerun=args.rerun,
                                     find_latency=args.find_latency,
                                     progress=lambda text, n=name: show(n, text))
        except LatencyProbeError as e:
            raise CommandError(str(e), EX_CONFIG) from None
    show.done()
    if args.json:
        print_json(reports if args.compare else reports[names[0]])
    elif args.compare:
        print_compare(reports)
    else:
        print_report(reports[names[0]])
    said = set()
    for r in reports.values():
        note = limit_note(r.get("intersample_check"), cfg.loop.rate_hz,
                          cfg.safety.predicted_error_limit_m)
        if note and note not in said:
            said.add(note)
            print(f"rtctl sim: warning: {note}", file=sys.stderr)
    failed = False
    for name, r in reports.items():
        failure = session_failure(r, cfg, realtime=args.realtime)
        if failure:
            failed = True
            print(f"rtctl sim: {name + ': ' if args.compare else ''}{failure}", file=sys.stderr)
    return EX_FAIL if failed and args.strict else 0


def session_failure(r: dict, cfg, realtime: bool) -> str:
    """Why a single session did not succeed (it did not end DONE: its schedule did not run to
    its end), with where its logs are and, for a realtime session of a free-running
    configuration, what tracks on a shared machine; "" when it ended DONE."""
    if r["final_state"] == "DONE":
        return ""
    faults = r.get("faults") or []
    running = [t["t_s"] for t in r.get("transitions") or [] if t["to"] == "RUNNING"]
    first = ""
    if faults:           # realtime stamps are the monotonic clock's: say when from START
        f = faults[0]
        when = (f"{f['t_s'] - running[0]:.3f} s after START" if running
                else "before START")
        first = f"; first fault {f['kind']} {when}"
    text = (f"the session ended in {r['final_state']}, not DONE{first}; report and logs in "
            f"{r['log_dir']} (rtctl inspect {r['log_dir']})")
    lat = r.get("latency_us") or {}
    if faults and faults[0]["kind"] == "latency" and "total_error_estimated" in lat:
        from rtctl.design.intersample import limit_note
        from rtctl.runtime.safety import latency_fault_hint
        too_fast = bool(limit_note(r.get("intersample_check"), cfg.loop.rate_hz,
                                   cfg.safety.predicted_error_limit_m))
        hint = latency_fault_hint(lat["total_error_estimated"] * 1e-6,
                                  lat.get("total_error_sigma", math.inf) * 1e-6,
                                  lat.get("command_designed", 0.0) * 1e-6,
                                  lat.get("sensor_designed", 0.0) * 1e-6, too_fast=too_fast)
        if hint:
            text += f"; {hint}"
    if realtime and not cfg.can.sync:
        text += ("; on a shared machine a realtime session needs synchronous cycles and the "
                 "look-ahead: try --scenario realtime (README, \"Scenarios\")")
    return text


def conversion_note(cfg) -> str:
    """What to say when the emulator's sensor latency (a conversion time: its encoder is
    latched at the sample's stamp) is not declared in can.sensor_conversion_s while the part
    is played by angle: the loop then extrapolates the angle over time it did not age."""
    lat, conv = cfg.plant_sim.sensor_latency_s, cfg.can.sensor_conversion_s
    if not cfg.reference.by_angle or lat <= conv + 1e-9:
        return ""
    err_rad = (lat - conv) * 2 * math.pi * cfg.reference.rpm / 60.0
    return (f"plant_sim.sensor_latency_s = {lat:g} s is the emulated sensor's conversion time "
            f"(its encoder is latched at the sample's stamp) but can.sensor_conversion_s = "
            f"{conv:g} s: the loop extrapolates the spindle angle over {(lat - conv) * 1e6:.0f} "
            f"us it did not age ({err_rad * 1e3:.1f} mrad of the part); set "
            f"can.sensor_conversion_s = {lat:g} to model the sensor as emulated")


def hold_note(cfg) -> str:
    """What to say when the design's amplifier hold (actuator.hold) is not the emulated
    amplifier's (plant_sim.amplifier_hold): the session then plays a machine the schedule was
    not designed for (the default part: FAULT latency, the field a period off in shape)."""
    design, emulated = cfg.actuator.hold, cfg.plant_sim.amplifier_hold
    if design == emulated:
        return ""
    return (f"actuator.hold = \"{design}\" (what the schedule is designed for) but "
            f"plant_sim.amplifier_hold = \"{emulated}\" (the emulated amplifier): the session "
            f"plays an amplifier the design does not model; set both to the machine's hold")


def _um(v) -> str:
    return "-" if v is None else f"{v * 1e6:.3f}"


def print_report(r: dict) -> None:
    print(f"session      {r['controller']}  ({r['cycles']} cycles at {r['rate_hz']:.0f} Hz, "
          f"final state {r['final_state']}; scenario {r.get('scenario') or '-'})")
    print(f"truth error  RMS {_um(r['truth_rms_error_m'])} um, max {_um(r['truth_max_error_m'])}"
          f" um (intersample)   measured RMS {_um(r['measured_rms_error_m'])} um")
    c = r.get("intersample_check")
    if c:
        print(f"predicted    RMS {_um(c['tip_rms_m'])} um, max {_um(c['tip_max_m'])} um "
              f"open loop between samples (the schedule on the design model refined in time, "
              f"{c['window']})")
    revs = r.get("revolution_rms_error_m") or []
    if revs:
        print("revolutions  RMS " + " ".join(f"{v * 1e6:.2f}" for v in revs[:12])
              + (" ..." if len(revs) > 12 else "") + " um")
    print(f"current      peak {r['peak_current_A']:.3f} A, limit violations "
          f"{r['limit_violations']}")
    c, lat = r["compute_us"], r["lateness_us"]
    core = {"compiled": "; angle core compiled", "python": "; angle core Python"}
    print(f"timing       compute p50 {c['p50']:.1f} us p99 {c['p99']:.1f} us; lateness p50 "
          f"{lat['p50']:.1f} us; overruns {r['overruns']}; dropped records "
          f"{r['dropped_records']}{core.get(r.get('angle_core', ''), '')}")
    if "realtime_factor" in r:
        print(f"speed        {r['simulated_s']:.3f} s simulated in {r['wall_s']:.2f} s "
              f"({r['realtime_factor']:.2f}x real time end to end; the cycles alone "
              f"{r['stepping_s']:.2f} s, {r['stepping_realtime_factor']:.2f}x)")
    else:
        print(f"realtime     bus {r['bus']['kind']}, {r['wall_s']:.1f} s wall")
    for f in r["faults"]:
        print(f"fault        t = {f['t_s']:.4f} s: {f['kind']}")
    print(f"logs         {r['log_dir']}  (figure {r['figure']})")


def settled_revolution_rms(r: dict, first: int = SETTLED_REVOLUTION) -> float | None:
    """The worst revolution RMS error [m] from revolution `first` (1-based) on; None if the
    session has fewer revolutions."""
    revs = (r.get("revolution_rms_error_m") or [])[first - 1:]
    return max(revs) if revs else None


def print_compare(reports: dict) -> None:
    scenarios = sorted({r.get("scenario") or "-" for r in reports.values()})
    print(f"scenario {', '.join(scenarios)}")
    settled = f"rev{SETTLED_REVOLUTION}+ max um"
    print(f"{'controller':<24} {'truth RMS um':>12} {'truth max um':>12} {settled:>13} "
          f"{'meas RMS um':>12} {'peak A':>7} {'state':>6}")
    for name, r in reports.items():
        print(f"{name:<24} {_um(r['truth_rms_error_m']):>12} {_um(r['truth_max_error_m']):>12} "
              f"{_um(settled_revolution_rms(r)):>13} {_um(r['measured_rms_error_m']):>12} "
              f"{r['peak_current_A']:>7.3f} {r['final_state']:>6}")
