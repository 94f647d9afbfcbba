"""`plant-sim` command line: `serve` (realtime on a bus) and `open-loop` (play a schedule).

Exit codes (`rtctl.host.exitcodes`): 0 ok, 65 bad schedule (EX_DATAERR), 69 bus unavailable
(EX_UNAVAILABLE), 70 internal error (EX_SOFTWARE: one line names it and the file holding its
traceback; `plant-sim --debug` prints the traceback), 73 cannot create the log (EX_CANTCREAT),
74 serve's truth log is incomplete (EX_IOERR: its writer failed or periods were dropped; the
report says what), 78 configuration error (EX_CONFIG), 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import sys
import time
from pathlib import Path

import can

from plant_sim.node import Emulator
from plant_sim.openloop import play_schedule, schedule_config, schedule_series, truth_tracking
from plant_sim.plant import TruthPlant
from plant_sim.server import StopFlag, serve
from plant_sim.truth_factory import initial_state_of, make_truth, truth_kind
from plant_sim.truth_writer import TruthWriter, TruthWriterConfig, TruthWriterError
from plant_sim.truthlog import TruthLog, truth_layout
from rtctl.config import Config, ConfigError, config_to_toml, model_hash
from rtctl.design.schedule import ScheduleError, load_schedule
from rtctl.host.cli import (
    CommandError,
    UserError,
    add_config_options,
    add_debug_option,
    config_from_args,
    run_command,
    set_crash_dir,
)
from rtctl.host.exitcodes import EX_CANTCREAT, EX_CONFIG, EX_DATAERR, EX_IOERR, EX_UNAVAILABLE
from rtctl.host.multicast_bus import open_python_can_bus
from rtctl.host.netns import bus_options
from rtctl.host.realtime import apply_realtime_settings, restore_gc

#: The errors that are the user's to fix (anything else is internal: exit 70).
USER_ERRORS = (UserError(ConfigError, "configuration error", EX_CONFIG),
               UserError(ScheduleError, "schedule error", EX_DATAERR))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="plant-sim", description="Emulated amplifier, "
                                "Terfenol-D transducer and position sensor on CAN.")
    add_debug_option(p)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="run the emulator in real time on a CAN bus")
    add_config_options(s)
    s.add_argument("--interface", help="python-can interface (default can.interface)")
    s.add_argument("--channel", help="python-can channel (default can.channel)")
    s.add_argument("--bitrate", type=int, help="nominal bitrate, bit/s (default can.bitrate)")
    s.add_argument("--fd", action="store_true", help="CAN FD frames (sets can.fd = true)")
    s.add_argument("--log", metavar="DIR", help="truth MCAP folder (default log.dir)")
    s.add_argument("--no-log", action="store_true", help="do not write the truth MCAP")
    s.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds (default: run until SIGTERM/SIGINT)")
    s.add_argument("--json", action="store_true", help="print the final report as JSON")
    o = sub.add_parser("open-loop", help="play a stored schedule into the emulator (no "
                       "controller) and report the truth tracking error")
    add_config_options(o)
    o.add_argument("--schedule", required=True, metavar="FILE", help="schedule file")
    o.add_argument("--json", action="store_true", help="print the report as JSON")
    o.add_argument("--log", metavar="DIR", help="also write the truth MCAP into DIR")
    return p


def _log_path(folder: str, stem: str) -> Path:
    d = Path(folder)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CommandError(f"cannot create log folder {d}: {e.strerror}", EX_CANTCREAT) from None
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    return d / f"{stem}-{stamp}.mcap"


def _truth_log(cfg: Config, plant: TruthPlant, folder: str, stem: str,
               batch_periods: int) -> TruthLog:
    path = _log_path(folder, stem)
    try:
        return TruthLog(path, plant, config_toml=config_to_toml(cfg),
                        batch_periods=batch_periods)
    except OSError as e:
        raise CommandError(f"cannot create {path}: {e.strerror}", EX_CANTCREAT) from None


def _truth_writer(cfg: Config, plant: TruthPlant, folder: str) -> TruthWriter:
    """Start serve's truth writer process on a new file in `folder`."""
    path = _log_path(folder, "plant_sim")
    writer = TruthWriter(TruthWriterConfig(path=path, layout=truth_layout(plant),
                                           config_toml=config_to_toml(cfg),
                                           session={"mode": "realtime"}))
    try:
        writer.start()
    except TruthWriterError as e:
        raise CommandError(f"truth log {path}: {e}", EX_CANTCREAT) from None
    return writer


def _warn(text: str) -> None:
    print(f"plant-sim: error: {text}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------- serve
def _serve_sets(args: argparse.Namespace) -> list[str]:
    sets = []
    if args.fd:
        sets.append("can.fd=true")
    if args.interface:
        sets.append(f"can.interface={json.dumps(args.interface)}")
    if args.channel:
        sets.append(f"can.channel={json.dumps(args.channel)}")
    if args.bitrate:
        sets.append(f"can.bitrate={args.bitrate}")
    return sets


def open_bus(cfg: Config) -> can.BusABC:
    """python-can bus by interface name; failure → CommandError with exit code 69."""
    c = cfg.can
    kwargs = {"interface": c.interface, "channel": c.channel, "bitrate": c.bitrate}
    if c.fd:
        kwargs.update(fd=True, data_bitrate=c.data_bitrate)
    try:
        return open_python_can_bus(**kwargs, **bus_options(c.interface, c.channel))  # netns
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError,
            TypeError) as e:
        raise CommandError(f"cannot open CAN bus interface={c.interface!r} "
                           f"channel={c.channel!r}: {e}", EX_UNAVAILABLE) from None


def cmd_serve(args: argparse.Namespace) -> int:
    cfg = config_from_args(args, options=_serve_sets(args))
    set_crash_dir(args, args.log or cfg.log.dir)
    plant = make_truth(cfg)
    stop = StopFlag()
    stop.install()
    bus = open_bus(cfg)
    writer = truth = None
    blocks: tuple[str, ...] = ()
    try:
        if not args.no_log:       # before the realtime settings: the child must not inherit them
            writer = _truth_writer(cfg, plant, args.log or cfg.log.dir)
            blocks = writer.block_names()
        # rtctl run's settings (gc.freeze included), on the emulator's own CPU
        for note in apply_realtime_settings(dataclasses.replace(cfg.loop, cpu=cfg.plant_sim.cpu)):
            if "failed" in note:
                print(f"plant-sim: warning: {note}", file=sys.stderr)
        t0 = time.monotonic_ns() + 20 * plant.period_ns
        emu = Emulator(cfg, bus, t0_ns=t0, truth_log=None if writer is None else writer.sink,
                       plant=plant)
        print(f"plant-sim: serving on {cfg.can.interface}:{cfg.can.channel} at "
              f"{cfg.loop.rate_hz:g} Hz{' (CAN FD)' if cfg.can.fd else ''}"
              f"{'' if writer is None else ', truth log ' + str(writer.path)}",
              file=sys.stderr, flush=True)
        report = serve(emu, busy_wait_us=cfg.loop.busy_wait_us, stop=stop,
                       duration_s=args.duration, truth=writer, warn=_warn)
    finally:
        restore_gc(cfg.loop)
        if writer is not None:
            truth = writer.stop()          # drains the ring, finishes the file, unlinks
        bus.shutdown()
    out = report.as_dict()
    out["truth_log"] = None if writer is None else str(writer.path)
    out["truth"] = None if truth is None else {**truth.as_dict(), "shared_memory": blocks}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"plant-sim: stopped after {report.cycles} cycles, {report.missed} missed, "
              f"lateness median {report.lateness_median_us:.1f} us max "
              f"{report.lateness_max_us:.1f} us, work median {report.work_median_us:.1f} us, "
              f"{report.commands} commands, "
              f"{report.rejected_frames} rejected frames", file=sys.stderr)
        if truth is not None:
            print(f"plant-sim: truth log {truth.path}: {truth.periods_written} periods "
                  f"({truth.records_written} records) in {truth.chunks} chunks, "
                  f"{truth.periods_dropped} dropped", file=sys.stderr)
    if truth is not None and not truth.complete:
        _warn(f"truth log {truth.path} is incomplete: {truth.periods_pushed} periods pushed, "
              f"{truth.periods_written} written, {truth.periods_dropped} dropped, "
              f"{truth.periods_discarded} discarded, {truth.periods_unread} unread; writer "
              f"{truth.phase.lower()}{': ' + truth.error_text if truth.error_text else ''}")
        return EX_IOERR
    return 0


# ----------------------------------------------------------------- open-loop
def cmd_open_loop(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.log:
        set_crash_dir(args, args.log)
    schedule = load_schedule(args.schedule)
    design_cfg = schedule_config(schedule)
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop,
                                                            rate_hz=schedule.rate_hz))
    plant = make_truth(cfg, rate_hz=schedule.rate_hz)
    notes = []
    if model_hash(cfg) != model_hash(design_cfg):
        notes.append("the configuration's model differs from the schedule's design: the truth "
                     "is built from the configuration (plus plant_sim.mismatch)")
    if schedule.meta.get("hold") != plant.params.hold:
        notes.append(f"the schedule was designed for the {schedule.meta.get('hold')} hold, "
                     f"the emulated amplifier uses {plant.params.hold}")
    log = None
    if args.log:
        log = _truth_log(cfg, plant, args.log, "open_loop", 1024)
    try:
        series, ramp_out_start_s = schedule_series(schedule)
        run = play_schedule(plant, series["u_star_A_per_m"], cfg.actuator.turns_per_m, log)
    finally:
        if log is not None:
            log.close()
    out = truth_tracking(run, schedule, series, ramp_out_start_s)
    out.update(substeps=plant.substeps, rate_hz=schedule.rate_hz, truth=truth_kind(plant),
               initial_state=initial_state_of(plant),
               design_rms_error_m=schedule.meta.get("design_rms_error_m"),
               truth_log=None if log is None else str(log.path), notes=notes)
    if args.json:
        print(json.dumps(out))
    else:
        for n in notes:
            print(f"plant-sim: note: {n}", file=sys.stderr)
        print(f"truth tracking error over {out['steps']} steps ({plant.substeps} substeps): "
              f"RMS {out['truth_rms_error_m'] * 1e6:.3f} um, max "
              f"{out['truth_max_error_m'] * 1e6:.3f} um")
        print(f"at the samples: RMS {out['sample_rms_error_m'] * 1e6:.3f} um; design "
              f"predicted {out['design_rms_error_m'] * 1e6:.3f} um; |truth - y*| max "
              f"{out['design_match_max_m'] * 1e6:.3f} um")
        print(f"peak current {out['peak_current_A']:.3f} A")
        if log is not None:
            print(f"truth log {log.path}")
    return 0


_COMMANDS = {"serve": cmd_serve, "open-loop": cmd_open_loop}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_command(_COMMANDS[args.command], args, "plant-sim", USER_ERRORS)


if __name__ == "__main__":
    sys.exit(main())
