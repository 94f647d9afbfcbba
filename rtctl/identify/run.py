"""`rtctl identify` end to end: excitation → session → log → fit → overlay, report, figure.

Without `log`: design the excitation for the configuration, save it as the session folder's
`excitation.schedule`, play it open loop (controller nonlinear-open) through the same loop,
safety and MCAP recording as `rtctl sim` (lockstep against the emulator, or `realtime` on a
bus), then fit that session. With `log`: fit an existing session (its folder or
controller.mcap). Everything is computed before anything is written; then the figure
(`identify.png`), the overlay (`identified.toml`, and `output` if given) and the report
(`identify.json`) are each written atomically into the session folder.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rtctl.config import Config
from rtctl.design.schedule import save_schedule
from rtctl.identify.data import EXCITATION_FILE, FitData, load_fit_data
from rtctl.identify.excitation import design_excitation, excitation_schedule
from rtctl.identify.fit import (
    FIXED,
    FREE,
    FitError,
    FitResult,
    Residual,
    combinations,
    correlation,
    fit,
    make_problem,
    parameter_intervals,
)
from rtctl.identify.overlay import overlay_toml, write_text_atomic
from rtctl.identify.plot import loops_figure

CONTROLLER = "nonlinear-open"
#: A fit whose validation residual exceeds this share of the stroke (RMS) does not explain
#: the data: refused (the goal is 1 %; the model at the truth's parameters reaches the noise).
VALIDATION_LIMIT_PERCENT = 3.0
OVERLAY = "identified.toml"
REPORT = "identify.json"
FIGURE = "identify.png"


def new_log_dir(root: Path, label: str) -> Path:
    from rtctl.sim.run import new_log_dir as _new
    return _new(root, label)


def record_excitation(cfg: Config, log_root: Path, *, realtime: bool = False,
                      interface: str | None = None, channel: str | None = None,
                      duration_scale: float = 1.0,
                      say: Callable[[str], None] = lambda text: None) -> Path:
    """Design and play the excitation; returns the session folder."""
    exc = design_excitation(cfg, duration_scale=duration_scale)
    sched = excitation_schedule(cfg, exc)
    log_dir = new_log_dir(log_root, "identify")
    log_dir.mkdir(parents=True, exist_ok=True)
    sched_path = log_dir / EXCITATION_FILE
    save_schedule(sched, sched_path)
    say(f"excitation: {sched.steps} samples ({sched.steps * cfg.dt_s:.2f} s), field "
        f"{exc.H_lo_A_per_m / 1e3:.1f} … {exc.H_hi_A_per_m / 1e3:.1f} kA/m, segments "
        + ", ".join(s.name for s in exc.segments))
    if realtime:
        from rtctl.sim.realtime import run_realtime
        run_realtime(cfg, sched_path, log_dir, controller=CONTROLLER, interface=interface,
                     channel=channel, say=say)
        return log_dir
    from rtctl.sim.session import run_lockstep
    run_lockstep(cfg, sched, log_dir, controller=CONTROLLER,
                 progress=lambda k, n: say(f"excitation cycle {k}/{n}"))
    return log_dir


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def strongest_correlations(rho: np.ndarray, threshold: float = 0.8) -> list:
    """Pairs of free parameters with |correlation| ≥ threshold, strongest first."""
    pairs = [(FREE[i], FREE[j], float(rho[i, j])) for i in range(len(FREE))
             for j in range(i + 1, len(FREE)) if abs(rho[i, j]) >= threshold]
    return [list(p) for p in sorted(pairs, key=lambda p: -abs(p[2]))]


def summarize(data: FitData, res: FitResult, y_fit: np.ndarray, wall: dict) -> dict:
    """The report: residuals, estimates with intervals, combinations, correlation, cost."""
    train, val = data.mask(False), data.mask(True)
    r = y_fit - data.y_m
    stroke = float(np.max(data.y_m) - np.min(data.y_m))
    val_rms = _rms(r[val])
    per_seg = {s.name: _rms(r[s.start:s.stop]) for s in data.segments}
    return {
        "log": str(data.log_path.resolve()), "log_sha256": data.log_sha256,
        "schedule_hash": data.schedule_hash,
        "segments": [s.as_dict() for s in data.segments],
        "stroke_m": stroke, "validation_rms_m": val_rms,
        "validation_rms_percent_of_stroke": 100.0 * val_rms / stroke,
        "training_rms_m": _rms(r[train]), "segment_rms_m": per_seg,
        "sigma_m": res.sigma_m, "free": list(FREE), "fixed": list(FIXED),
        "fixed_values": {k: getattr(res.params, k) for k in FIXED},
        "parameters": parameter_intervals(res), "combinations": res.combos,
        "bootstrap": res.bootstrap,
        "correlation": {"names": list(FREE),
                        "matrix": np.round(correlation(res), 4).tolist(),
                        "strongest": strongest_correlations(correlation(res))},
        "starts": [{"index": s.index, "cost": s.cost, "nfev": s.nfev, "status": s.status,
                    "wall_s": s.wall_s} for s in res.starts],
        "wall_s": wall,
    }


def identify(cfg: Config, log_root: Path, *, log: str | Path | None = None,
             starts: int = 4, workers: int = 2, bootstrap: int = 16, seed: int = 1,
             output: Path | None = None, realtime: bool = False,
             interface: str | None = None, channel: str | None = None,
             substeps: int = 4, duration_scale: float = 1.0, engine: str = "local",
             progress: Callable[[str], None] | None = None) -> dict:
    """Record (unless `log`) and fit; write overlay, figure and report; return the report.
    Raises DataError / FitError (exit 65) with nothing written by the fit."""
    say = progress or (lambda text: None)
    t0 = time.perf_counter()
    if log is None:
        log = record_excitation(cfg, log_root, realtime=realtime, interface=interface,
                                channel=channel, duration_scale=duration_scale, say=say)
    t_rec = time.perf_counter() - t0
    data = load_fit_data(log)
    say(f"log {data.log_path}: {data.y_m.size} samples, segments "
        + ", ".join(s.name for s in data.segments))
    prob = make_problem(data.config, data.u_A_per_m, data.y_m, data.mask(False),
                        substeps=substeps)
    t1 = time.perf_counter()
    res = fit(prob, starts=starts, workers=workers, seed=seed, bootstrap=bootstrap,
              engine=engine, progress=say)
    t_fit = time.perf_counter() - t1
    resid = Residual(prob)
    y_fit = resid.model.tip_m(res.params)
    report = summarize(data, res, y_fit, {"record": t_rec, "fit": t_fit})
    if not report["validation_rms_percent_of_stroke"] <= VALIDATION_LIMIT_PERCENT:
        raise FitError(f"{data.log_path}: the fitted model misses the validation segment by "
                       f"{report['validation_rms_percent_of_stroke']:.2f} % of the stroke "
                       f"RMS (limit {VALIDATION_LIMIT_PERCENT} %): the model does not explain "
                       f"this actuator; nothing written")
    report["combinations_config"] = combinations(data.config, res.params)
    text = overlay_toml(data.config, res.params, report)
    folder = data.log_path.parent
    report["figure"] = str(loops_figure(folder / FIGURE, data.u_A_per_m, data.y_m, y_fit,
                                        data.segments, f"rtctl identify — {folder.name}"))
    report["overlay"] = str(folder / OVERLAY)
    write_text_atomic(folder / OVERLAY, text)
    if output is not None:
        write_text_atomic(Path(output), text)
        report["output"] = str(output)
    report["wall_s"]["total"] = time.perf_counter() - t0
    write_text_atomic(folder / REPORT, json.dumps(report, indent=2, sort_keys=True))
    return report
