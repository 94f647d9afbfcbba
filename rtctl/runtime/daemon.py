"""`rtctl run`: the loop as a daemon on a real bus, with recorder, control socket, systemd.

Start-up order: load and check the schedule against the configuration (rate, hold mode, model
hash) → open the bus → (`--check` stops here, nothing energized) → start the recorder process
→ control socket → loop. SIGTERM/SIGINT request a stop: the loop ramps the current to zero,
disables the amplifier, and only then exits; the recorder drains and finishes the MCAP file.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can

from rtctl import __version__
from rtctl.config import Config, config_to_toml, model_hash
from rtctl.design.intersample import limit_note, schedule_check
from rtctl.design.schedule import Schedule, ScheduleError, load_schedule
from rtctl.host.exitcodes import EX_CANTCREAT, EX_CONFIG, EX_DATAERR, EX_UNAVAILABLE
from rtctl.host.multicast_bus import open_python_can_bus
from rtctl.host.netns import bus_options
from rtctl.host.realtime import apply_realtime_settings, restore_gc
from rtctl.learning import learner_for, load_table, save_table, table_path
from rtctl.protocol import AmplifierMode
from rtctl.recording.record import LoopState
from rtctl.recording.recorder import RecorderConfig, RecorderHandle
from rtctl.recording.writer import SessionInfo
from rtctl.runtime.busio import BusIO
from rtctl.runtime.capture import CapturingBus
from rtctl.runtime.clock import MonotonicClock
from rtctl.runtime.compiled import UNAVAILABLE
from rtctl.runtime.control_socket import ControlServer, default_socket_path
from rtctl.runtime.housekeeping import Housekeeping
from rtctl.runtime.loop import ControlLoop
from rtctl.runtime.rt_budget import RtBudget, throttling_cap
from rtctl.runtime.safety import Fault, Request, latency_fault_hint, lookahead_note
from rtctl.runtime.sdnotify import SystemdNotifier

_REQ = {"start": Request.START, "stop": Request.STOP, "clear": Request.CLEAR,
        "arm": Request.ARM}


class DaemonError(RuntimeError):
    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def check_schedule(cfg: Config, sched: Schedule, path: str) -> None:
    """The schedule must have been designed for this configuration (else exit 78)."""
    problems = []
    if abs(sched.rate_hz - cfg.loop.rate_hz) > 1e-9:
        problems.append(f"rate {sched.rate_hz:g} Hz vs loop.rate_hz = {cfg.loop.rate_hz:g}")
    if sched.meta["hold"] != cfg.actuator.hold:
        problems.append(f"hold {sched.meta['hold']!r} vs actuator.hold = "
                        f"{cfg.actuator.hold!r}")
    if sched.meta["model_hash"] != model_hash(cfg):
        problems.append("model hash differs (plant, hysteresis, actuator, reference or design "
                        "settings changed since it was designed)")
    if problems:
        raise DaemonError(f"schedule {path} does not match the configuration: "
                          f"{'; '.join(problems)}; redesign with `rtctl design` on this "
                          f"configuration", EX_CONFIG)


#: The counts of the daemon's last line ("rtctl run: stopped in …; N cycles, …"), as
#: `_serve` writes it; the optional fields are those older daemons did not write.
_FINAL_LINE = re.compile(
    r"(\d+) cycles, (\d+) overruns, (?:\d+ sends refused by the bus, )?"
    r"(?:\d+ late commands withheld, )?(?:\d+ deadlines yielded to the RT cap, )?"
    r"(\d+) records written, (\d+) dropped")


def final_counts(text: str) -> dict[str, int] | None:
    """{cycles, overruns, written, dropped} of the daemon's last line in `text`, or None."""
    m = _FINAL_LINE.search(text)
    if m is None:
        return None
    return dict(zip(("cycles", "overruns", "written", "dropped"), map(int, m.groups()),
                    strict=True))


def open_bus(cfg: Config, interface: str | None, channel: str | None) -> can.BusABC:
    iface = interface or cfg.can.interface
    chan = channel or cfg.can.channel
    kwargs = {"bitrate": cfg.can.bitrate}
    if cfg.can.fd:
        kwargs.update(fd=True, data_bitrate=cfg.can.data_bitrate)
    try:
        return open_python_can_bus(interface=iface, channel=chan, receive_own_messages=False,
                                   **kwargs, **bus_options(iface, chan))   # udp_multicast: netns
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
        raise DaemonError(f"CAN bus {iface}:{chan} unavailable: {e}", EX_UNAVAILABLE) from None


@dataclass
class RunOptions:
    schedule_path: str
    interface: str | None = None
    channel: str | None = None
    log_dir: str | None = None
    rerun: str = ""
    autostart: bool = False
    check: bool = False
    controller: str = "nonlinear-lqg"
    socket_path: Path | None = None
    max_seconds: float | None = None
    capture: str | None = None


def _learner(cfg: Config, sched: Schedule, opt: RunOptions, out):
    """Repetitive learner (if asked for), starting from `<schedule>.learning.npz` if present."""
    table_file = table_path(opt.schedule_path)
    table = None
    if (cfg.learning.enabled or opt.controller.endswith("-learning")) and table_file.exists():
        table = load_table(table_file, sched)
        print(f"rtctl run: starting learned from {table_file}", file=out)
    return learner_for(cfg, sched, opt.controller, table), table_file


def log_path(log_dir: Path, prefix: str = "rtctl") -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    return log_dir / f"{prefix}-{stamp}.mcap"


def read_schedule(path: str) -> Schedule:
    """`load_schedule` with every failure as exit 65 naming the file: a ScheduleError, and
    whatever a damaged archive raises from zipfile or numpy directly (no input file may end
    as an internal error)."""
    try:
        return load_schedule(path)
    except ScheduleError as e:
        raise DaemonError(f"schedule error: {e}", EX_DATAERR) from None
    except Exception as e:  # noqa: BLE001 - no input file may end in a traceback
        raise DaemonError(f"schedule error: {path}: not a readable schedule file "
                          f"({type(e).__name__}: {e})", EX_DATAERR) from None


def run_daemon(cfg: Config, opt: RunOptions, out=None) -> int:
    out = sys.stdout if out is None else out      # the current one (tests replace it)
    sched = read_schedule(opt.schedule_path)
    check_schedule(cfg, sched, opt.schedule_path)
    note = limit_note(schedule_check(sched), cfg.loop.rate_hz,
                      cfg.safety.predicted_error_limit_m)
    if note:
        print(f"warning: {note}", file=out)
    la_note = lookahead_note(cfg)
    if la_note:
        print(f"note: {la_note}", file=out)
    if cfg.reference.by_angle and UNAVAILABLE:
        print(f"note: {UNAVAILABLE}", file=out)
    bus = open_bus(cfg, opt.interface, opt.channel)
    if opt.capture and not opt.check:
        bus = CapturingBus(bus, opt.capture)
    try:
        if opt.check:
            print(f"check ok: schedule {opt.schedule_path} ({sched.steps} steps at "
                  f"{sched.rate_hz:g} Hz, hash {sched.content_hash[:12]}) matches the "
                  f"configuration; bus {bus.channel_info} is up; nothing energized", file=out)
            return 0
        return _serve(cfg, opt, sched, bus, out)
    finally:
        bus.shutdown()


def _serve(cfg: Config, opt: RunOptions, sched: Schedule, bus, out) -> int:
    log_dir = Path(opt.log_dir or cfg.log.dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    path = log_path(log_dir)
    session = SessionInfo(config_toml=config_to_toml(cfg), schedule_hash=sched.content_hash,
                          extra={"controller": opt.controller, "mode": "realtime",
                                 "rtctl": __version__})
    rec = RecorderHandle(RecorderConfig(path=path, flush_period_s=cfg.log.flush_s,
                                        max_file_bytes=cfg.log.max_file_bytes,
                                        session=session, rerun=opt.rerun,
                                        rerun_every=cfg.log.rerun_decimation))
    learner, table_file = _learner(cfg, sched, opt, out)
    loop = ControlLoop(cfg, sched, BusIO(bus, cfg.can), MonotonicClock(
        int(cfg.loop.busy_wait_us * 1e3)), rec, controller=opt.controller,
        autostart=opt.autostart, learning=learner)     # before the socket: it answers at once
    server = ControlServer(opt.socket_path or default_socket_path(), lambda: {
        **loop.status(), "log": str(path),
        "recorder_error": rec.error() if rec.pid is not None else ""},
        lambda cmd: loop.sup.request(_REQ[cmd]))
    try:
        server.start()
    except OSError as e:
        hint = "" if isinstance(e, PermissionError) else "; choose a shorter --socket path"
        raise DaemonError(f"control socket {server.path}: cannot listen ({e}){hint}",
                          EX_CANTCREAT) from None
    try:
        rec.start()
    except BaseException:
        server.close()
        raise
    notifier = SystemdNotifier()
    stopping = {"flag": False, "since": 0.0}
    too_fast = bool(limit_note(schedule_check(sched), cfg.loop.rate_hz,   # the warning's case
                               cfg.safety.predicted_error_limit_m))

    def on_signal(signum, frame):
        if not stopping["flag"]:
            stopping["flag"], stopping["since"] = True, time.monotonic()
            loop.sup.request(Request.STOP)

    def on_transition(tr):
        if tr.to_state == LoopState.ARMED:
            notifier.ready(f"ARMED, log {path}")
        print(f"{tr.from_state.name} -> {tr.to_state.name}: {tr.cause}", file=out, flush=True)
        if tr.to_state == LoopState.FAULT and tr.cause_code & Fault.LATENCY:
            hint = latency_fault_hint(*loop.latency_estimate_s, cfg.design.delay_s,
                                      cfg.design.sensor_delay_s, too_fast=too_fast)
            if hint:
                print(f"latency: {hint}", file=out, flush=True)

    loop.on_transition = on_transition
    keeper = _housekeeping(notifier, loop, rec, out)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    t_end = time.monotonic() + opt.max_seconds if opt.max_seconds else None
    keeper.start()                  # before the realtime settings: not SCHED_FIFO, any CPU
    notes = apply_realtime_settings(cfg.loop)
    cap = throttling_cap() if os.sched_getscheduler(0) == os.SCHED_FIFO else None
    if cap is not None:               # keep the FIFO loop under the kernel's RT cap itself
        loop.rt_budget = RtBudget(cap, loop.period_ns, loop.clock.busy_wait_ns)
        notes.append(f"rt throttling: FIFO capped at {cap:.0%} of each period "
                     f"(kernel.sched_rt_runtime_us); the loop keeps its share under "
                     f"{loop.rt_budget.target:.0%}")
    print(f"rtctl run: log {path}; {'; '.join(notes) or 'no realtime settings'}", file=out,
          flush=True)

    def stop() -> bool:
        if t_end is not None and time.monotonic() > t_end and not stopping["flag"]:
            on_signal(None, None)
        if stopping["flag"]:
            timeout = cfg.safety.ramp_down_s + 1.0
            return loop.safe or time.monotonic() - stopping["since"] > timeout
        return False
    try:
        loop.busio.discard_pending()      # frames queued while starting are stale
        loop.run(stop)
        for _ in range(3):       # a few explicit disables after the ramp
            loop.cycle(loop.last_k + 1, time.monotonic_ns())
    except Exception:
        # a bug in the loop: do not leave the amplifier at its last setpoint until its
        # watchdog; disable it at once (no ramp: the code that ramps just failed)
        loop.busio.send_command(0.0, False, AmplifierMode.OFF, time.monotonic_ns())
        print("rtctl run: internal error in the loop; amplifier disabled", file=out,
              flush=True)
        raise
    finally:
        keeper.draining = True          # no more cycles; the shutdown and drain are progress
        restore_gc(cfg.loop)
        server.close()
        notifier.stopping()
        try:
            stats = rec.stop(timeout_s=10.0)
        finally:           # only now: a second SIGTERM while the recorder drains is ignored
            keeper.stop()
            for s, h in old.items():
                signal.signal(s, h)
    if learner is not None and loop.sup.state == LoopState.DONE:
        save_table(learner, table_file)
        print(f"rtctl run: learned table saved to {table_file}", file=out)
    print(f"rtctl run: stopped in {loop.sup.state.name}; {loop.counters.cycles} cycles, "
          f"{loop.counters.overruns} overruns, {loop.busio.tx_errors} sends refused by the "
          f"bus, {loop.counters.commands_withheld} late commands withheld, "
          f"{loop.counters.rt_yields} deadlines yielded to the RT cap, "
          f"{stats.cycles_written} records written, "
          f"{stats.cycles_dropped} dropped; log {path}", file=out)
    if stats.error_text:
        print(f"rtctl run: recorder error: {stats.error_text}; {stats.cycles_discarded} "
              f"records discarded, the log is incomplete", file=out)
    return 0


def _housekeeping(notifier: SystemdNotifier, loop: ControlLoop, rec: RecorderHandle,
                  out) -> Housekeeping:
    """The watchdog pings (half of WATCHDOG_USEC, while the loop's cycle count moves), the
    STATUS line and the recorder's first error, on a thread of their own: nothing of this
    runs inside the loop's cycle."""
    def status_text() -> str:
        c = loop.counters
        return f"{loop.sup.state.name} cycles={c.cycles} overruns={c.overruns}"

    return Housekeeping(notifier, lambda: loop.counters.cycles, status_text, rec.error,
                        lambda line: print(line, file=out, flush=True))
