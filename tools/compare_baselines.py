"""rtctl against its baselines, on the same emulated plant, scenario by scenario, in one run.

    python tools/compare_baselines.py [--quick] [--out FILE.md] [--json FILE]
                                      [--scenarios a,b] [--controllers a,b] [--workers K]
                                      [--log DIR]

Runs every controller × scenario of `rtctl.baselines.compare` (rtctl's default, the paper's
method with the linearized coupling, a linear LQG from python-control; each with the schedule
alone and with feedback) through `rtctl.sim.run.simulate` into a temporary log root (scenarios
on a local process pool of K workers, default 2) and prints markdown tables with the command,
date and machine. Durations: machining 0.25 s, paper profile 2.5 s at 100 Hz (`--quick`:
0.1 s and 1.5 s).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rtctl.baselines.compare import (
    CONTROLLERS,
    REFERENCE,
    RELAXED_SAFETY,
    ScenarioTask,
    duration_sets,
    run_scenario,
    scenarios,
    select,
)
from rtctl.sweep.engine import LocalEngine


def machine() -> dict:
    import scipy

    try:
        import control
        pc = control.__version__
    except ImportError:
        pc = "missing"
    return {"platform": platform.platform(), "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "python-control": pc}


# ------------------------------------------------------------------------------ report
def _um(v) -> str:
    return "–" if v is None else f"{v * 1e6:.3f}"


def _x(v) -> str:
    return "–" if v is None else f"{v:.2f}×"


def _state(r: dict) -> str:
    if r["status"] == "refused":
        return "refused"
    if r["final_state"] == "FAULT" and r["faults"]:
        f = r["faults"][0]
        text = f"FAULT at {f['t_s']:.3f} s ({f['kind']})"
    else:
        text = r["final_state"]
    n = r.get("limit_violations") or 0
    return text + (f", {n} limit violations" if n else "")


def _full(r: dict) -> str:
    """Full-profile RMS / max (µm); from the relaxed rerun when the run faulted."""
    if "relaxed" not in r:
        return "same"
    end = "" if r["full_state"] == "DONE" else f", {r['full_state']}"
    return f"{_um(r['full_rms_error_m'])} / {_um(r['full_max_error_m'])}{end}"


def scenario_table(name: str, note: str, rows: list[dict]) -> list[str]:
    out = [f"### {name}", "", note, "",
           "| controller | what | truth RMS (µm) | truth max (µm) | peak current (A) | "
           "peak slew (A/s) | end | full profile, safety relaxed: RMS / max (µm) | "
           "RMS / rtctl | max / rtctl |",
           "|---|---|---:|---:|---:|---:|---|---:|---:|---:|"]
    for r in rows:
        if r["status"] == "refused":
            out.append(f"| `{r['controller']}` | {r['label']} | – | – | – | – | refused: "
                       f"{r['reason']} | – | – | – |")
            continue
        mark = " †" if r["final_state"] == "FAULT" else ""
        out.append(f"| `{r['controller']}` | {r['label']} | {_um(r['truth_rms_error_m'])}{mark}"
                   f" | {_um(r['truth_max_error_m'])}{mark} | {r['peak_current_A']:.3f} | "
                   f"{r['peak_slew_A_per_s']:.0f} | {_state(r)} | {_full(r)} | "
                   f"{_x(r['rms_ratio'])} | {_x(r['max_ratio'])} |")
    return out + [""]


def summary_table(results: list[dict]) -> list[str]:
    names = [c["controller"] for c in results[0]["rows"]] if results else []
    out = ["| scenario | " + " | ".join(f"`{n}`" for n in names) + " |",
           "|---|" + "---:|" * len(names)]
    for sc in results:
        cells = []
        for r in sc["rows"]:
            if r["status"] == "refused":
                cells.append("refused")
            elif "relaxed" in r:
                cells.append(f"FAULT ({_um(r['full_rms_error_m'])})")
            else:
                cells.append(_um(r["truth_rms_error_m"]))
        out.append(f"| {sc['scenario']} | " + " | ".join(cells) + " |")
    return out + [""]


#: A baseline "wins" a scenario when its full-profile RMS is below this fraction of rtctl's
#: and its own run did not end in FAULT; within ±3 % it ties.
WIN_RATIO = 0.97


def wins(results: list[dict]) -> list[str]:
    """Scenarios where a baseline beats or ties rtctl on truth RMS, or runs where it cannot."""
    out = []
    for sc in results:
        ref = next((r for r in sc["rows"] if r["controller"] == REFERENCE), None)
        for r in sc["rows"]:
            if r["controller"] == REFERENCE or r["status"] != "ran" or ref is None:
                continue
            if ref["status"] != "ran":
                out.append(f"- {sc['scenario']}: `{r['controller']}` ran where rtctl's design "
                           f"was refused")
                continue
            if r["final_state"] == "FAULT" or r["rms_ratio"] is None:
                continue
            word = ("wins" if r["rms_ratio"] < WIN_RATIO
                    else "ties" if r["rms_ratio"] <= 1 / WIN_RATIO else "")
            if word:
                out.append(f"- {sc['scenario']}: `{r['controller']}` {word}, "
                           f"{_um(r['truth_rms_error_m'])} µm RMS vs rtctl "
                           f"{_um(ref['full_rms_error_m'])} µm ({_x(r['rms_ratio'])})")
    return out or ["- none: rtctl has the lowest truth RMS in every scenario"]


def markdown(doc: dict) -> str:
    m = doc["machine"]
    lines = ["# rtctl against its baselines", "",
             f"Command: `{doc['command']}`  ", f"Date: {doc['date']}  ",
             f"Machine: {m['platform']}, {m['cpu_count']} CPUs, Python {m['python']}, "
             f"numpy {m['numpy']}, scipy {m['scipy']}, python-control {m['python-control']}  ",
             f"Durations: {doc['durations']}; wall time {doc['wall_s']:.0f} s with "
             f"{doc['workers']} worker(s).", "",
             "Truth intersample error over the schedule window (µm). † = the session ended in "
             "FAULT (the safety layer stopped it: tip outside the envelope or an innovation "
             "above the limit); its error covers the time before the fault only, so the same "
             "session was rerun with the envelope and innovation checks opened "
             f"(`{' '.join(RELAXED_SAFETY)}`; amplifier limits unchanged) to give the "
             "full-profile error. Ratios use the full-profile numbers, against `rtctl` "
             "(nonlinear Eq. 11 + LQG) in the same scenario.", "",
             "## Summary (truth RMS, µm; FAULT (x) = faulted, x with safety relaxed)", ""]
    lines += summary_table(doc["results"])
    lines += ["## Where a baseline wins or ties (RMS within 3 %)", ""] + wins(doc["results"]) + [""]
    lines += ["## Per scenario", ""]
    for sc in doc["results"]:
        lines += scenario_table(sc["scenario"], f"{sc['note']} — `{' '.join(sc['sets'])}`",
                                sc["rows"])
    return "\n".join(lines)


# ------------------------------------------------------------------------------ main
def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def _say(text: str) -> None:
    print(f"compare: {text}", file=sys.stderr, flush=True)


def _report_progress(sc: dict) -> None:
    for row in sc["rows"]:
        _say(f"{sc['scenario']:<20} {row['controller']:<14} "
             + (f"RMS {_um(row['truth_rms_error_m'])} um, {row['final_state']}"
                if row["status"] == "ran" else f"refused: {row['reason']}"))


def run_all(scs, ctrls, quick: bool, root: Path, workers: int) -> list[dict]:
    """Every scenario (in-process for one worker, else on a local process pool)."""
    tasks = [ScenarioTask(sc, (*sc.sets, *duration_sets(sc, quick)), tuple(ctrls), str(root))
             for sc in scs]
    results: list = [None] * len(tasks)
    if workers <= 1:
        for i, t in enumerate(tasks):
            results[i] = run_scenario(t)
            _report_progress(results[i])
        return results
    with LocalEngine(min(workers, len(tasks))) as engine:
        for i, out in engine.map_unordered(run_scenario, tasks):
            if isinstance(out, BaseException):
                raise out
            results[i] = out
            _report_progress(out)
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="short durations (a test)")
    p.add_argument("--out", metavar="FILE.md", help="write the markdown report here too")
    p.add_argument("--json", metavar="FILE", help="write every row as JSON")
    p.add_argument("--scenarios", default="", help="comma-separated subset of scenarios")
    p.add_argument("--controllers", default="", help="comma-separated subset of controllers")
    p.add_argument("--workers", type=int, default=2, help="scenarios in parallel (default 2)")
    p.add_argument("--log", metavar="DIR", help="keep the session logs here (default: temp)")
    args = p.parse_args(argv)
    try:
        scs = select(scenarios(), _names(args.scenarios), "scenario")
        ctrls = select(CONTROLLERS, _names(args.controllers), "controller")
    except ValueError as e:
        p.error(str(e))
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rtctl-compare-") as tmp:
        root = Path(args.log) if args.log else Path(tmp)
        results = run_all(scs, ctrls, args.quick, root, args.workers)
    doc = {"command": "python tools/compare_baselines.py "
                      + shlex.join(sys.argv[1:] if argv is None else argv),
           "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
           "machine": machine(), "quick": args.quick, "workers": args.workers,
           "wall_s": time.perf_counter() - t0,
           "durations": ("machining 0.1 s (ramps 0.02 s), paper 1.5 s (ramps 0.25 s)"
                         if args.quick else
                         "machining 0.25 s (ramps 0.05 s), paper 2.5 s (ramps 0.5 s)"),
           "results": results}
    text = markdown(doc)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
