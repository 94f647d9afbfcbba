"""rtctl against its baselines: the controllers, the scenarios and one scenario's sessions.

Controllers (each with the schedule alone and with feedback):
- `rtctl` / `rtctl-open`: rtctl's default, the nonlinear schedule designed with the quadratic
  coupling (Eq. 11) plus the perturbation LQG (`nonlinear-lqg`), or the schedule alone;
- `paper` / `paper-open`: the paper's method, the nonlinear schedule designed with the
  linearized coupling (Eq. 28, `actuator.force_law=linear` in the design configuration only)
  plus the perturbation LQG; the emulator is always quadratic (`plant_sim.params`);
- `pc-linear-lqg` / `linear-lq`: a linear LQG from python-control, the linear LQ schedule
  (Eqs. 31–36) with K_fb and the Kalman gain from `control.dlqr` / `control.dlqe`
  (`rtctl.baselines.python_control`), or the linear schedule alone.

`run_scenario(task)` runs every controller of one scenario with `rtctl.sim.run.simulate` on the
same emulated plant and returns the rows: truth intersample RMS and maximum error, peak
current and slew, end state, and — when the product run ends in FAULT (the safety layer stops
a controller whose tip leaves the envelope or whose innovation is too large) — the same
session rerun with the envelope and innovation checks opened, for the full-profile error.
A design the pipeline refuses (a current or slew limit) is a row with the reason. Schedules
come from the cache shared between processes (`rtctl.design.cache.cached_schedule`), so
scenarios can run on a process pool.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.baselines.python_control import python_control_gains
from rtctl.config import load_config
from rtctl.design.cache import cached_schedule
from rtctl.design.nonlinear import DesignError
from rtctl.recording.reader import read_session
from rtctl.sim.run import simulate


@dataclass(frozen=True)
class Controller:
    """One row: which design (quadratic | eq28 | linear-pc) and which loop controller."""
    name: str
    design: str
    loop: str
    label: str


CONTROLLERS = (
    Controller("rtctl", "quadratic", "nonlinear-lqg", "nonlinear Eq. 11 + LQG (rtctl default)"),
    Controller("rtctl-open", "quadratic", "nonlinear-open", "nonlinear Eq. 11, schedule alone"),
    Controller("paper", "eq28", "nonlinear-lqg", "nonlinear Eq. 28 + LQG (paper's method)"),
    Controller("paper-open", "eq28", "nonlinear-open", "nonlinear Eq. 28, schedule alone"),
    Controller("pc-linear-lqg", "linear-pc", "linear-lqg",
               "linear LQ + LQG from python-control"),
    Controller("linear-lq", "linear-pc", "linear-lq", "linear LQ schedule alone"),
)
REFERENCE = "rtctl"

#: The paper's numerical settings (docs/paper_reproduction.md, tools/reproduce_paper.py).
PAPER_SETS = ("loop.rate_hz=100", "reference.kind=paper", "reference.stroke_m=0.0001",
              "reference.frequency_hz=2.0", "design.Q=1e12", "design.R=1e-10", "design.P=-1",
              "design.q1=1e16", "design.q2=1e11", "design.R_fb=1e-12", "design.V=1e8",
              "design.W=1e-7")
MISMATCH = ("kL", "cD", "b", "Hc")


@dataclass(frozen=True)
class Scenario:
    """One case: its `--set` overrides (durations are added per run) and a note."""
    name: str
    sets: tuple
    paper: bool = False
    note: str = ""


def scenarios() -> tuple[Scenario, ...]:
    """The default machining case, the paper's case and the harder cases of the issue."""
    out = [Scenario("machining", (), note="default: 3000 rpm, 2 lobes, 100 µm, 2 kHz")]
    out.append(Scenario("paper", PAPER_SETS, True, "paper's profile and weights at 100 Hz"))
    out.append(Scenario("paper-delay", PAPER_SETS + ("plant_sim.latency_s=0.03",), True,
                        "paper's δt = 0.03 s timing offset, unknown to the controller"))
    for key in MISMATCH:
        out.append(Scenario(f"mismatch-{key}", (f"plant_sim.mismatch.{key}=1.1",),
                            note=f"truth {key} × 1.1"))
    out.append(Scenario("mismatch-all", tuple(f"plant_sim.mismatch.{k}=1.1" for k in MISMATCH),
                        note="kL, cD, b, Hc all × 1.1"))
    out.append(Scenario("noise-0.2um", ("plant_sim.sensor_noise_m=2e-7",),
                        note="0.2 µm RMS sensor noise"))
    out.append(Scenario("latency-1-cycle", ("plant_sim.latency_s=0.0005",),
                        note="one 2 kHz period of unmodelled latency"))
    out.append(Scenario("latency-1-cycle-known", ("plant_sim.latency_s=0.0005",
                                                  "design.delay_s=0.0005"),
                        note="the same latency, known to the design (design.delay_s): "
                             "modelled in the LQG, schedule played ahead"))
    out.append(Scenario("5kHz-canfd", ("loop.rate_hz=5000", "can.fd=true"),
                        note="5 kHz on CAN FD"))
    out.append(Scenario("4-lobes", ("reference.lobes=4",), note="4 lobes (200 Hz)"))
    return tuple(out)


def duration_sets(sc: Scenario, quick: bool) -> tuple[str, ...]:
    """Durations: machining 0.25 s (quick 0.1 s); paper 2.5 s profile (quick 1.5 s)."""
    if sc.paper:
        return (("reference.duration_s=1.5", "reference.ramp_s=0.25") if quick
                else ("reference.duration_s=2.5", "reference.ramp_s=0.5"))
    return (("reference.duration_s=0.1", "reference.ramp_s=0.02") if quick
            else ("reference.duration_s=0.25", "reference.ramp_s=0.05"))


def design_for(sets: tuple, design: str, cache: Path, memo: dict):
    """The schedule of a design for a scenario's overrides (cached by model hash; a refused
    design raises DesignError). eq28 designs with the linearized coupling; the emulator stays
    quadratic because it never reads actuator.force_law."""
    if design == "quadratic":
        return cached_schedule(load_config(None, sets), "nonlinear", cache)[0]
    if design == "eq28":
        cfg28 = load_config(None, (*sets, "actuator.force_law=linear"))
        return cached_schedule(cfg28, "nonlinear", cache)[0]
    cfg = load_config(None, sets)
    base = cached_schedule(cfg, "linear", cache)[0]
    if base.content_hash not in memo:
        memo[base.content_hash] = python_control_gains(base, cfg.design)
    return memo[base.content_hash]


#: Where the product run ends in FAULT, the same session again with the envelope and
#: innovation checks opened (amplifier limits unchanged) gives the full-profile error.
RELAXED_SAFETY = ("safety.envelope_min_m=-0.001", "safety.envelope_max_m=0.001",
                  "safety.innovation_limit_m=0.001")


def _session(cfg, c: Controller, sched, root: Path, label: str) -> dict:
    t0 = time.perf_counter()
    rep = simulate(cfg, c.loop, root, schedule=sched, label=label)
    cycles = read_session(Path(rep["log_dir"]) / "controller.mcap").cycles
    slew = np.abs(np.diff(cycles["current_cmd_A"])) * cfg.loop.rate_hz
    return {"wall_s": time.perf_counter() - t0,
            "peak_slew_A_per_s": float(slew.max()) if slew.size else 0.0,
            "truth_rms_error_m": rep["truth_rms_error_m"],
            "truth_max_error_m": rep["truth_max_error_m"],
            "peak_current_A": rep["peak_current_A"], "final_state": rep["final_state"],
            "faults": rep.get("faults", []), "limit_violations": rep.get("limit_violations"),
            "revolution_rms_error_m": rep.get("revolution_rms_error_m", []),
            "schedule_hash": rep["schedule_hash"]}


def run_one(sets: tuple, c: Controller, root: Path, memo: dict) -> dict:
    """One controller × scenario; returns the row (refused with the reason if it must).

    `full_*` are the full-profile numbers: the run's own, or (if it ended in FAULT) those of
    the rerun with RELAXED_SAFETY, stored under `relaxed`."""
    row = {"controller": c.name, "label": c.label, "loop": c.loop, "design": c.design}
    try:
        sched = design_for(sets, c.design, root / ".cache", memo)
    except DesignError as e:
        return {**row, "status": "refused", "reason": str(e)}
    row.update(status="ran", **_session(load_config(None, sets), c, sched, root, c.name))
    full = row
    if row["final_state"] == "FAULT":
        cfg = load_config(None, (*sets, *RELAXED_SAFETY))
        full = row["relaxed"] = _session(cfg, c, sched, root, c.name + "-relaxed")
    row["full_rms_error_m"] = full["truth_rms_error_m"]
    row["full_max_error_m"] = full["truth_max_error_m"]
    row["full_state"] = full["final_state"]
    return row


def add_ratios(rows: list[dict]) -> None:
    """Full-profile RMS and max ratios against rtctl in the same scenario."""
    ref = next((r for r in rows if r["controller"] == REFERENCE and r["status"] == "ran"), None)
    for r in rows:
        ok = ref is not None and r["status"] == "ran" and bool(ref["full_rms_error_m"])
        r["rms_ratio"] = r["full_rms_error_m"] / ref["full_rms_error_m"] if ok else None
        r["max_ratio"] = r["full_max_error_m"] / ref["full_max_error_m"] if ok else None


def select(items, names: list[str], what: str) -> list:
    """The items named (all if none); unknown names raise ValueError listing the known."""
    if not names:
        return list(items)
    known = {i.name: i for i in items}
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown {what} {', '.join(bad)}; known: {', '.join(known)}")
    return [known[n] for n in names]


@dataclass(frozen=True)
class ScenarioTask:
    """One scenario to run (picklable): its overrides, the controllers, where to log."""
    scenario: Scenario
    sets: tuple
    controllers: tuple
    log_root: str


def run_scenario(task: ScenarioTask) -> dict:
    """Every controller of one scenario; rows with ratios against rtctl."""
    memo: dict = {}
    rows = [run_one(task.sets, c, Path(task.log_root), memo) for c in task.controllers]
    add_ratios(rows)
    return {"scenario": task.scenario.name, "note": task.scenario.note,
            "sets": list(task.sets), "rows": rows}
