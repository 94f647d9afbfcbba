"""Benchmark the angle-synchronous (orbit) design: time and file size against part length.

    python tools/bench_orbit_design.py [--quick] [--json OUT] [--sections N]

Writes a polar profile with N axial sections (default 5; a table every 5°: an oval of
2 lobes whose depth grows 5 % a section, a 4th harmonic turning along the axis and a
once-per-revolution term), then designs `reference.sync = "angle"` schedules
(`rtctl.design.pipeline.design_schedule`) for parts of 1, 10, 60 and 600 s (`--quick`: 1 and
600 s) at 3000 rpm, 2 kHz, with the feed set so that the 60 s part crosses every section.
Reports per length: design wall time, schedule file size, the orbit's repeat residual, the
speed-band check (σ = 1 + b/√3) and the blending check; and the per-cycle cost of the
playback lookup (`rtctl.design.playback.playback`: orbit one section / five sections, ramp)
against an empty Python call measured in the same run (best of 7 × 20000 calls).

Goals (issue 15): the 60 s, 5-section part designed in ≤ 10 s on a 2-core machine, its file
≤ 10 MB, design time independent of the part's length (600 s over 1 s within 1.3×). The
machines are shared: the process CPU time and the 1-minute load are printed beside the wall
time, and the length ratio is judged on CPU time (the same work whatever the neighbours do).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.playback import OrbitTable, playback
from rtctl.design.schedule import save_schedule

LENGTHS_S = (1.0, 10.0, 60.0, 600.0)
QUICK_LENGTHS_S = (1.0, 600.0)
GOAL_S = 10.0
GOAL_BYTES = 10e6
GOAL_RATIO = 1.3
RPM = 3000.0


def write_profile(path: Path, sections: int, spacing_m: float = 0.01) -> None:
    """The benchmark's polar profile (module docstring) as TOML, radius in µm."""
    lines = ['units = "um"', 'angle_units = "deg"']
    for k in range(sections):
        lines += ["", "[[section]]", f"z_m = {k * spacing_m!r}", "points = ["]
        for deg in range(0, 360, 5):
            th = math.radians(deg)
            d = (40.0 * (1.0 + 0.05 * k) * (1.0 - math.cos(2 * th))
                 + 3.0 * math.cos(4 * th + 0.3 * k) + 1.0 * (1.0 + math.cos(th)))
            lines.append(f"  [{deg}, {d:.6f}],")
        lines.append("]")
    path.write_text("\n".join(lines) + "\n")


def run(lengths, sections: int, folder: Path) -> list[dict]:
    prof = folder / "part.toml"
    write_profile(prof, sections)
    feed = 0.01 * (sections - 1) / (RPM / 60.0 * 60.0) if sections > 1 else 0.0
    rows = []
    for length in lengths:
        cfg = load_config(None, [
            'reference.kind="polar"', f'reference.profile_file="{prof}"',
            'reference.sync="angle"', f"reference.rpm={RPM}",
            f"reference.duration_s={length}", f"reference.feed_m_per_rev={feed!r}"])
        t0, c0 = time.perf_counter(), time.process_time()
        sched = design_schedule(cfg)
        design_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        out = folder / f"part-{length:g}s.schedule"
        save_schedule(sched, out)
        o = sched.meta["orbit"]
        rows.append({"length_s": length, "design_s": design_s, "cpu_s": cpu_s,
                     "load_1min": os.getloadavg()[0], "bytes": out.stat().st_size,
                     "solves": o["solves"], "residual": o["residual"],
                     "speed_check": o.get("speed_check"), "blend_check": o.get("blend_check")})
        last = sched
    return rows, last


def lookup_cost_us(sched) -> dict:
    """Per-call cost (µs) of the playback lookups, best of 7 × 20000, and an empty call."""
    import timeit
    pb = playback(sched)
    one = OrbitTable(sched.orbit_coeffs[:1], sched.section_z_m[:1], pb.band)
    z_mid = float(sched.section_z_m[:2].mean())
    calls = {"empty_call": lambda: None,
             "orbit_one_section": lambda: one.at(1.234, 1.005),
             "orbit_sections_blended": lambda: pb.orbit.at(1.234, 1.005, z_mid),
             "ramp": lambda: pb.ramp_in.at(3.21, 1.005)}
    return {k: min(timeit.repeat(f, number=20000, repeat=7)) / 20000 * 1e6
            for k, f in calls.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", metavar="OUT")
    p.add_argument("--sections", type=int, default=5)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        rows, sched = run(QUICK_LENGTHS_S if a.quick else LENGTHS_S, a.sections, Path(tmp))
    cost = lookup_cost_us(sched)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {sys.version.split()[0]}")
    print("| length s | design s (CPU s, load) | file MB | solves | repeat residual field A/m, "
          "tip nm | speed check played tip rms/max nm | blend check played tip rms/max nm |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        sc, bc, res = r["speed_check"] or {}, r["blend_check"] or {}, r["residual"]
        print(f"| {r['length_s']:g} | {r['design_s']:.2f} ({r['cpu_s']:.2f}, "
              f"{r['load_1min']:.1f}) | {r['bytes'] / 1e6:.2f} | "
              f"{r['solves']} | {res['field_A_per_m']:.2f}, {res['tip_m'] * 1e9:.2f} | "
              f"{sc.get('played_tip_rms_m', float('nan')) * 1e9:.1f}/"
              f"{sc.get('played_tip_max_m', float('nan')) * 1e9:.1f} | "
              f"{bc.get('played_tip_rms_m', float('nan')) * 1e9:.1f}/"
              f"{bc.get('played_tip_max_m', float('nan')) * 1e9:.1f} |")
    print("lookup per call (us): " + ", ".join(f"{k} {v:.2f}" for k, v in cost.items()))
    by = {r["length_s"]: r for r in rows}
    ratio = by[max(by)]["cpu_s"] / by[min(by)]["cpu_s"]
    goal = {"design_s_60": by.get(60.0, by[max(by)])["design_s"],
            "bytes_60": by.get(60.0, by[max(by)])["bytes"], "ratio_longest_shortest": ratio}
    ok = (goal["design_s_60"] <= GOAL_S and goal["bytes_60"] <= GOAL_BYTES
          and ratio <= GOAL_RATIO)
    print(f"goal: design {goal['design_s_60']:.2f} s (<= {GOAL_S}), file "
          f"{goal['bytes_60'] / 1e6:.2f} MB (<= {GOAL_BYTES / 1e6:g}), longest/shortest CPU "
          f"{ratio:.2f} (<= {GOAL_RATIO}): {'met' if ok else 'NOT met'}")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "goal": goal, "met": ok,
                                            "lookup_us": cost}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
