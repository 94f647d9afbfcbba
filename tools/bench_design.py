"""Benchmark the offline design: solve time against horizon and element count.

    python tools/bench_design.py [--quick] [--json OUT] [--repeats R]

Designs the nonlinear schedule (`rtctl.design.pipeline.design_schedule`, quadratic coupling,
default 2 kHz machining profile: 3000 rpm, 2 lobes, 100 µm) for horizons of 0.25, 0.5, 1 and
2 s and N = 4, 8, 16 elements, and reports the wall time per step. Machines here are shared
VMs, so each design is also expressed as a ratio against a baseline measured in the same run
on the same horizon: one forward response `SampledTransducer.respond(u*)` (HEM + rod), the
unit of work the solver repeats in its line search. Times are the minimum over the repeats.

Goal: one second of the schedule (2,000 steps, N = 8) designed in ≤ 2 s, growing linearly
with the horizon (exponent of time against steps ≤ 1.15 over the horizons measured).
Prints a markdown table and the machine; `--json OUT` also writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import scipy

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.model.transducer import SampledTransducer

HORIZONS_S = (0.25, 0.5, 1.0, 2.0)
ELEMENTS = (4, 8, 16)
QUICK_HORIZONS_S = (0.25, 0.5, 1.0)
QUICK_ELEMENTS = (8,)
GOAL_ELEMENTS = 8
GOAL_HORIZON_S = 1.0
GOAL_DESIGN_S = 2.0
GOAL_EXPONENT = 1.15


@dataclass(frozen=True)
class Row:
    """One measured design."""
    elements: int
    horizon_s: float
    steps: int
    design_s: float
    per_step_us: float
    respond_s: float
    design_over_respond: float
    iterations: int
    factorizations: int
    design_rms_error_m: float


def machine_info() -> dict:
    """What the numbers were measured on."""
    return {"platform": platform.platform(), "machine": platform.machine(),
            "processor": platform.processor(), "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__}


def _min_time(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def bench_one(elements: int, horizon_s: float, repeats: int) -> Row:
    """Time one design and its baseline (forward response of the same horizon)."""
    cfg = load_config(None, [f"reference.duration_s={horizon_s}", f"plant.elements={elements}"])
    design_s, sched = _min_time(lambda: design_schedule(cfg, "nonlinear"), repeats)
    model = SampledTransducer.from_config(cfg)
    u = sched.u_star_A_per_m
    respond_s, _ = _min_time(lambda: model.respond(u), max(5, repeats))
    steps = sched.steps
    solve = sched.meta["solve"]
    return Row(elements, horizon_s, steps, design_s, design_s / steps * 1e6, respond_s,
               design_s / respond_s, int(solve["iterations"]), int(solve["factorizations"]),
               float(sched.meta["design_rms_error_m"]))


def growth_exponent(rows: list[Row], elements: int) -> float:
    """Least-squares slope of log(design time) against log(steps) for one N."""
    sel = [r for r in rows if r.elements == elements]
    if len(sel) < 2:
        return float("nan")
    x = np.log([r.steps for r in sel])
    y = np.log([r.design_s for r in sel])
    return float(np.polyfit(x, y, 1)[0])


def goal_check(rows: list[Row]) -> dict:
    """The 1 s / N = 8 / ≤ 2 s goal and linear growth, as numbers and verdicts."""
    hit = [r for r in rows if r.elements == GOAL_ELEMENTS and r.horizon_s == GOAL_HORIZON_S]
    exp = growth_exponent(rows, GOAL_ELEMENTS)
    out = {"goal_design_s": GOAL_DESIGN_S, "goal_exponent": GOAL_EXPONENT,
           "measured_design_s": hit[0].design_s if hit else None,
           "exponent": exp}
    out["time_ok"] = bool(hit and hit[0].design_s <= GOAL_DESIGN_S)
    out["linear_ok"] = bool(np.isfinite(exp) and exp <= GOAL_EXPONENT)
    return out


def markdown_table(rows: list[Row]) -> str:
    lines = ["| N | horizon (s) | steps | design (s) | per step (µs) | respond (ms) | "
             "design / respond | iterations | factorizations |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r.elements} | {r.horizon_s:g} | {r.steps} | {r.design_s:.3f} | "
                     f"{r.per_step_us:.0f} | {r.respond_s * 1e3:.1f} | "
                     f"{r.design_over_respond:.1f} | {r.iterations} | {r.factorizations} |")
    return "\n".join(lines)


def report_text(rows: list[Row], goal: dict, machine: dict) -> str:
    t = goal["measured_design_s"]
    t_txt = "not measured" if t is None else f"{t:.3f} s"
    verdict_t = "holds" if goal["time_ok"] else "does NOT hold"
    verdict_l = "holds" if goal["linear_ok"] else "does NOT hold"
    return "\n".join([
        markdown_table(rows), "",
        f"Goal: {GOAL_HORIZON_S:g} s of the 2 kHz schedule, N = {GOAL_ELEMENTS}, in ≤ "
        f"{GOAL_DESIGN_S:g} s: {t_txt} — {verdict_t}.",
        f"Linear growth (N = {GOAL_ELEMENTS}): time ∝ steps^{goal['exponent']:.2f} "
        f"(≤ {GOAL_EXPONENT}) — {verdict_l}.",
        "Machine: " + ", ".join(f"{k} = {v}" for k, v in machine.items()),
    ])


def run(horizons: tuple[float, ...], elements: tuple[int, ...], repeats: int) -> list[Row]:
    design_schedule(load_config(None, ["reference.duration_s=0.25", "plant.elements=4"]))
    return [bench_one(n, h, repeats) for n in elements for h in horizons]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 8 only, horizons ≤ 1 s")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    ap.add_argument("--repeats", type=int, default=None, help="repeats per design (min taken)")
    args = ap.parse_args(argv)
    horizons = QUICK_HORIZONS_S if args.quick else HORIZONS_S
    elements = QUICK_ELEMENTS if args.quick else ELEMENTS
    repeats = args.repeats or (1 if args.quick else 3)
    t0 = time.perf_counter()
    rows = run(horizons, elements, repeats)
    goal = goal_check(rows)
    machine = machine_info()
    print(report_text(rows, goal, machine))
    print(f"(benchmark ran in {time.perf_counter() - t0:.1f} s, {repeats} repeat(s) each)")
    if args.json is not None:
        args.json.write_text(json.dumps({"machine": machine, "repeats": repeats,
                                         "rows": [asdict(r) for r in rows], "goal": goal},
                                        indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
