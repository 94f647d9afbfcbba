"""`rtctl sim` end to end: schedule (cached by model hash), session, metrics, figure."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rtctl.analysis.figure import session_figure
from rtctl.analysis.metrics import (
    controller_metrics,
    log_config,
    on_controller_clock,
    running_window_ns,
    truth_metrics,
)
from rtctl.config import Config, model_hash
from rtctl.design.cache import cached_schedule
from rtctl.design.intersample import schedule_check
from rtctl.design.schedule import Schedule
from rtctl.host.exitcodes import EX_IOERR
from rtctl.learning import learner_for, save_table
from rtctl.recording.reader import LogError, read_session
from rtctl.runtime.compiled import use_compiled
from rtctl.runtime.controller import LQGController
from rtctl.sim.session import run_lockstep

SCHEDULE_KIND = {"nonlinear-lqg": "nonlinear", "nonlinear-open": "nonlinear",
                 "linear-lq": "linear", "linear-lqg": "linear",
                 "nonlinear-lqg-learning": "nonlinear"}
#: `rtctl sim` only: the nonlinear LQG on a schedule played by time whatever reference.sync
#: says (what angle-synchronous playback is compared with: a spindle that is no clock).
TIME_VARIANT = "nonlinear-lqg-time"
SIM_CONTROLLERS = (*SCHEDULE_KIND, TIME_VARIANT)


def played_by_time(cfg: Config, controller: str) -> tuple[Config, str]:
    """(cfg, controller) to run for a `rtctl sim` controller name: TIME_VARIANT is
    nonlinear-lqg with reference.sync = "time"."""
    if controller != TIME_VARIANT:
        return cfg, controller
    return (dataclasses.replace(cfg, reference=dataclasses.replace(cfg.reference,
                                                                   sync="time")),
            "nonlinear-lqg")



def new_log_dir(root: Path, label: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    base = root / f"{stamp}-{label}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = Path(f"{base}-{n}")
    return path


def session_report(log_dir: Path, controller_log: Path, truth_log: Path) -> tuple:
    """Metrics of a finished session, from its two logs (what `rtctl inspect` shows too)."""
    from rtctl.recording.truth_format import read_truth

    log = read_session(controller_log)
    cfg = log_config(log.meta)
    truth = on_controller_clock(read_truth(truth_log), log.cycles, cfg)
    window = running_window_ns(log.cycles)
    report = controller_metrics(log.cycles, log.events, cfg)
    report.update(truth_metrics(truth, window, cfg))
    report["log_dir"] = str(log_dir)
    report["controller"] = label_of(log.meta)
    report["scenario"] = cfg.plant_sim.scenario if cfg is not None else ""
    return report, truth, log.cycles, window, cfg


def _recorded_latency_error(cycles) -> tuple[float, float]:
    """(δ̂, σ) at the last RUNNING cycle that had an estimate, (nan, nan) without one. A log
    from before the field reads zeros there (the reader fills absent fields with 0): a σ the
    loop recorded is never 0 (NaN, inf or > 0), so all-zero σ is an absent field."""
    nan = (float("nan"), float("nan"))
    sig = cycles["latency_error_sigma_s"]
    if not np.any(sig != 0.0):
        return nan
    err = cycles["latency_error_s"]
    got = np.flatnonzero(np.isfinite(err) & (cycles["schedule_index"] >= 0))
    return (float(err[got[-1]]), float(sig[got[-1]])) if got.size else nan


def latency_report(cycles, sched: Schedule, cfg: Config | None, found=None) -> dict:
    """The report's `latency_us` block: the controller's latency estimate and the truth's.

    The estimate is `LQGController.latency_error_s` as the loop ran it (the record's
    latency_error_s at its last RUNNING cycle with an estimate). The innovation sees only the
    loop's total latency error (sensor + command: the same input-to-measurement delay), so
    `total_error_estimated` is that sum and it is attributed to the command path
    (`command_estimated`; `sensor_estimated` is the designed sensor latency, which the sensor's
    stamps do not contradict). `*_true`: the latencies the emulator ran with
    (plant_sim.sensor_latency_s, plant_sim.latency_s, applied exactly). With `found` (a
    `latency_probe.FoundLatency`: the session was designed for what the probe found)
    `sensor_estimated` and `command_estimated` are the probe's values plus the session's own
    remaining error (on the command path), and `found` holds the probe's figures. A log from
    before that record field is replayed from its innovations (the same arithmetic; a cycle with
    innovation 0 fused no sample) when its schedule is a time schedule; an angle-synchronous
    one's nominal follows the spindle, which a log cannot replay: NaN."""
    err_s, sigma_s = _recorded_latency_error(cycles)
    if not np.isfinite(err_s) and getattr(sched, "layout", "time") == "time":
        ctrl = LQGController(sched, feedback=False)
        prev = -1
        for j, nu in zip(cycles["schedule_index"].tolist(), cycles["innovation_m"].tolist(),
                         strict=True):
            if j < 0:
                continue
            if j < prev:                 # re-armed and started again: the loop resets too
                ctrl.reset()
            ctrl.observe_latency(j, nu if nu != 0.0 else None)
            prev = j
        err_s, sigma_s = ctrl.latency_error_s
    timing = sched.meta.get("timing", {})
    sens_d = float(timing.get("sensor_delay_s", 0.0))
    cmd_d = float(timing.get("command_delay_s", 0.0))
    us = 1e6
    out = {"sensor_designed": sens_d * us, "command_designed": cmd_d * us,
           "total_error_estimated": err_s * us, "total_error_sigma": sigma_s * us,
           "sensor_estimated": sens_d * us, "command_estimated": (cmd_d + err_s) * us,
           "sensor_true": None, "command_true": None, "fault_limit": None}
    if cfg is not None:
        ps = cfg.plant_sim
        out.update(sensor_true=ps.sensor_latency_s * us, command_true=ps.latency_s * us,
                   fault_limit=(cfg.design.delay_uncertainty_s
                                + cfg.safety.latency_fault_margin_s) * us)
    if found is not None:
        out["found"] = found.as_us()
    return out


def _realtime_probe(log_root: Path, interface, channel, say: Callable[[str], None]):
    from rtctl.sim.realtime import run_realtime

    def run_probe(pcfg: Config):
        cached_schedule(pcfg, "nonlinear", log_root / ".cache")
        path = log_root / ".cache" / f"nonlinear-{model_hash(pcfg)[:24]}.schedule"
        log_dir = new_log_dir(log_root, "latency-probe-realtime")
        res = run_realtime(pcfg, path, log_dir, controller="nonlinear-open",
                           interface=interface, channel=channel, say=say)
        return read_session(res["controller_log"]).cycles, log_dir
    return run_probe


def simulate_realtime(cfg: Config, controller: str, log_root: Path, *,
                      interface: str | None = None, channel: str | None = None,
                      progress: Callable[[str], None] | None = None,
                      find_latency: bool = False) -> dict:
    """The realtime variant: `plant-sim serve` and `rtctl run` as two processes on the bus
    `rtctl.sim.realtime.choose_bus` picks; the report's "bus" says which ran and why the
    faster ones did not. An unreadable log is a RealtimeError (exit 74). `find_latency`: as
    in `simulate`, with the probe run in real time on the same bus."""
    from rtctl.sim.realtime import RealtimeError, run_realtime

    say = progress or (lambda text: None)
    name = controller
    cfg, controller = played_by_time(cfg, controller)
    found = None
    if find_latency:
        from rtctl.sim import latency_probe
        found = latency_probe.find_latency(
            cfg, _realtime_probe(log_root, interface, channel, say), say)
        cfg = latency_probe.with_found_latency(cfg, found)
    kind = SCHEDULE_KIND[controller]
    sched, _ = cached_schedule(cfg, kind, log_root / ".cache")
    sched_path = log_root / ".cache" / f"{kind}-{model_hash(cfg)[:24]}.schedule"
    log_dir = new_log_dir(log_root, f"sim-realtime-{name}")
    t0 = time.perf_counter()
    res = run_realtime(cfg, sched_path, log_dir, controller=controller, interface=interface,
                       channel=channel, say=say)
    wall = time.perf_counter() - t0
    try:
        report, truth, cycles, window, log_cfg = session_report(log_dir, res["controller_log"],
                                                                res["truth_log"])
    except LogError as e:     # e.g. the recorder died: the daemon said why in its output
        said = [ln.strip() for ln in res["output"].splitlines() if "recorder" in ln]
        raise RealtimeError(f"the realtime session on bus {res['bus']['kind']} left an "
                            f"unreadable log: {e}" + (f"; rtctl run said: {said[-1]}"
                                                      if said else ""), EX_IOERR) from None
    report.update(wall_s=wall, mode="realtime", bus=res["bus"], emulator=res["emulator"],
                  schedule_hash=sched.content_hash, angle_core=angle_core(sched),
                  intersample_check=schedule_check(sched),
                  latency_us=latency_report(cycles, sched, log_cfg, found))
    report["figure"] = str(session_figure(log_dir / "report.png", truth, cycles, window,
                                          log_cfg, f"rtctl sim --realtime — {controller}"))
    (log_dir / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    return report


def label_of(meta: dict) -> str:
    return meta.get("session", {}).get("controller", "")


def _lockstep_probe(log_root: Path, say: Callable[[str], None]):
    def run_probe(pcfg: Config):
        sched, _ = cached_schedule(pcfg, "nonlinear", log_root / ".cache")
        log_dir = new_log_dir(log_root, "latency-probe")
        result = run_lockstep(pcfg, sched, log_dir, controller="nonlinear-open")
        return read_session(result.controller_log).cycles, log_dir
    return run_probe


def angle_core(sched: Schedule) -> str:
    """What played the spindle's angle: "compiled" (`rtctl.runtime.compiled`), "python" (the
    core is not built), "" for a schedule played by time."""
    if getattr(sched, "layout", "time") != "orbit":
        return ""
    return "compiled" if use_compiled(True) else "python"


def simulate(cfg: Config, controller: str, log_root: Path, *, rerun: str = "",
             progress: Callable[[str], None] | None = None, learning=None,
             schedule: Schedule | None = None, label: str | None = None,
             find_latency: bool = False) -> dict:
    """Design (or reuse) the schedule, run one lockstep session, write report and figure.

    `schedule` overrides the designed one (e.g. a baseline's gains); `label` names the run.
    `find_latency`: first find the latencies with an open-loop probe session
    (`rtctl.sim.latency_probe`) and design for what it found instead of design.delay_s and
    design.sensor_delay_s; the report's `latency_found` says what it found.
    """
    say = progress or (lambda text: None)
    name = controller
    cfg, controller = played_by_time(cfg, controller)
    label = label or (name if name != controller else None)
    found = None
    if find_latency:
        from rtctl.sim import latency_probe
        found = latency_probe.find_latency(cfg, _lockstep_probe(log_root, say), say)
        cfg = latency_probe.with_found_latency(cfg, found)
    kind = SCHEDULE_KIND[controller]
    if schedule is None:
        sched, cached = cached_schedule(cfg, kind, log_root / ".cache",
                                        lambda i, r, J: say(f"design iteration {i}, "
                                                            f"residual {r:.2e}"))
    else:
        sched, cached = schedule, True
    say(f"schedule: {sched.meta['kind']}, {sched.steps} steps "
        f"({'cached' if cached else 'designed'})")
    if learning is None:
        learning = learner_for(cfg, sched, controller)
    log_dir = new_log_dir(log_root, f"sim-{label or controller}")
    t0 = time.perf_counter()
    result = run_lockstep(cfg, sched, log_dir, controller=controller, rerun=rerun,
                          learning=learning,
                          progress=lambda k, n: say(f"cycle {k}/{n}"))
    wall = time.perf_counter() - t0
    report, truth, cycles, window, log_cfg = session_report(log_dir, result.controller_log,
                                                            result.truth_log)
    sim_s = result.cycles / cfg.loop.rate_hz
    report.update(wall_s=wall, simulated_s=sim_s, realtime_factor=sim_s / wall if wall else 0.0,
                  stepping_s=result.stepping_s,
                  stepping_realtime_factor=sim_s / result.stepping_s if result.stepping_s else 0.0,
                  schedule_hash=sched.content_hash, dropped_records=result.dropped_records,
                  angle_core=angle_core(sched), intersample_check=schedule_check(sched),
                  latency_us=latency_report(cycles, sched, log_cfg, found))
    report["controller"] = name if name != controller else report["controller"]
    fig = session_figure(log_dir / "report.png", truth, cycles, window, log_cfg,
                         f"rtctl sim — {name}")
    report["figure"] = str(fig)
    if learning is not None:
        save_table(learning, log_dir / "learning.npz")
        report["learning_table"] = str(log_dir / "learning.npz")
    (log_dir / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    return report
