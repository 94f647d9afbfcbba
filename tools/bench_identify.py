"""Benchmark `rtctl identify` (issue 17): goal figures and the fit's cost against the number
of starting points and workers.

    python tools/bench_identify.py [--goal] [--starts 1,2,4,8] [--workers 1,2]

Truth: the independent truth with the issue's offsets (χ_m +9 %, M0 −8 %, b +8 %, H_c −9 %,
k_L +10 %, c_D −10 %, absolute `plant_sim.truth_parameters`) and 0.2 µm sensor noise. One
excitation session is recorded (lockstep); every fit is of that same log (bootstrap off for
the cost table). `--goal` also designs from the overlay and runs nonlinear-open and
nonlinear-lqg on the same truth, against the Table-1 design. Prints Markdown.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

TRUTH_TOML = """[plant_sim]
sensor_noise_m = 2e-7

[plant_sim.truth_parameters]
chi_m = 16.35
M0 = 253000.0
b = 16200.0
Hc = 3003.0
kL = 1.65e7
cD = 3.33e6
"""


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", default="1,2,4,8")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--goal", action="store_true")
    args = ap.parse_args()
    from rtctl.config import load_config
    from rtctl.identify.data import load_fit_data
    from rtctl.identify.fit import fit, make_problem
    from rtctl.identify.run import identify, record_excitation

    tmp = Path(tempfile.mkdtemp(prefix="bench-identify-"))
    scen = tmp / "truth.toml"
    scen.write_text(TRUTH_TOML)
    cfg = load_config(None, [f"plant_sim.scenario={str(scen)!r}".replace("'", '"')])
    print(f"machine: {machine()}; truth: independent, offsets as in tools/bench_identify.py, "
          f"0.2 um noise\n")
    t0 = time.perf_counter()
    folder = record_excitation(cfg, tmp)
    t_rec = time.perf_counter() - t0
    t0 = time.perf_counter()
    rep = identify(cfg, tmp, log=folder, starts=4, workers=2, bootstrap=8,
                   output=tmp / "identified.toml")
    t_id = time.perf_counter() - t0
    print("| step | wall s |\n|---|---|")
    print(f"| excitation session ({rep['segments'][-1]['stop']} samples, lockstep) | "
          f"{t_rec:.1f} |")
    print(f"| fit, 4 starts, 2 workers, bootstrap 8, overlay + figure | {t_id:.1f} |")
    print(f"| total | {t_rec + t_id:.1f} |\n")
    print(f"validation residual RMS {rep['validation_rms_m'] * 1e6:.3f} um = "
          f"{rep['validation_rms_percent_of_stroke']:.3f} % of the stroke\n")
    truth = load_config(None, [f'plant_sim.scenario="{scen}"'])
    from rtctl.identify.fit import combinations
    from rtctl.identify.model import ModelParams
    p_true = ModelParams.from_config(cfg).replace(
        **{k: v for k, v in truth.plant_sim.truth_parameters.items()})
    true_c = combinations(cfg, p_true)
    print("| combination | truth | estimate | 95 % interval (Jacobian) | bootstrap 95 % | "
          "inside |\n|---|---|---|---|---|---|")
    for name, v in rep["combinations"].items():
        b = rep["bootstrap"]["combinations"][name]
        inside = v["lo"] <= true_c[name] <= v["hi"]
        print(f"| {name} | {true_c[name]:.6g} | {v['value']:.6g} | {v['lo']:.6g} … "
              f"{v['hi']:.6g} | {b['lo']:.6g} … {b['hi']:.6g} | {'yes' if inside else 'NO'} |")
    data = load_fit_data(folder)
    prob = make_problem(data.config, data.u_A_per_m, data.y_m, data.mask(False))
    print("\n| starts | workers | fit wall s | best cost (m²/2) | evaluations of the best |")
    print("|---|---|---|---|---|")
    for w in (int(x) for x in args.workers.split(",")):
        for s in (int(x) for x in args.starts.split(",")):
            t0 = time.perf_counter()
            res = fit(prob, starts=s, workers=w, bootstrap=0)
            wall = time.perf_counter() - t0
            print(f"| {s} | {w} | {wall:.1f} | {res.best.cost:.4e} | {res.best.nfev} |")
    if args.goal:
        _goal(scen, tmp)
    return 0


def _goal(scen: Path, tmp: Path) -> None:
    from rtctl.config import load_config
    from rtctl.sim.run import simulate
    print("\n| design | controller | truth RMS um | truth max um |\n|---|---|---|---|")
    for label, path in (("Table 1", None), ("identified", tmp / "identified.toml")):
        cfg = load_config(path, [f'plant_sim.scenario="{scen}"'])
        for ctrl in ("nonlinear-open", "nonlinear-lqg"):
            r = simulate(cfg, ctrl, tmp / "sim")
            print(f"| {label} | {ctrl} | {r['truth_rms_error_m'] * 1e6:.3f} | "
                  f"{r['truth_max_error_m'] * 1e6:.3f} |")


if __name__ == "__main__":
    raise SystemExit(main())
