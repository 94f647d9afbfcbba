"""Tracking against latency: nonlinear-open, today's LQG (delays unmodelled) and the timing-true
LQG (delays in the design), lockstep, on the truth it names.

    python tools/bench_latency.py [--truth design-model|independent] [--kind sensor command]
                                  [--latencies-us 0 50 150 ...] [--jobs 2] [--out DIR]

For each latency τ and kind (sensor: plant_sim.sensor_latency_s = τ; command:
plant_sim.latency_s = τ, applied exactly by the emulator, on or off its substep grid) it
runs the default scenario three ways and prints the truth's intersample RMS error (µm):

- `open`: nonlinear-open with the delays known to the design (the schedule alone, solved for
  the command delay; a sensor delay does not affect it);
- `lqg-today`: nonlinear-lqg designed without delays (design.delay_s = sensor_delay_s = 0);
- `lqg-timing`: nonlinear-lqg with design.delay_s / design.sensor_delay_s = τ.

Writes a Markdown table to stdout and a PNG figure (log scale) to docs/figures/ unless --out.
Deterministic (lockstep, seeded); each run designs its schedule (a few seconds) and runs ~0.5 s
of profile.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

DEFAULT_US = (0, 50, 130, 150, 333, 500, 750, 1000)
VARIANTS = ("open", "lqg-today", "lqg-timing")


def _sets(kind: str, tau_s: float, variant: str, truth: str) -> tuple[list[str], str]:
    plant = "plant_sim.sensor_latency_s" if kind == "sensor" else "plant_sim.latency_s"
    design = "design.sensor_delay_s" if kind == "sensor" else "design.delay_s"
    sets = [f"plant_sim.truth={truth}", f"{plant}={tau_s!r}"]
    if variant != "lqg-today":
        sets.append(f"{design}={tau_s!r}")
    return sets, ("nonlinear-open" if variant == "open" else "nonlinear-lqg")


def run_one(args: tuple[str, float, str, str]) -> tuple[str, float, str, float, str]:
    """(kind, τ, variant, truth RMS m, final state) of one lockstep session."""
    kind, tau_s, variant, truth = args
    from rtctl.config import load_config
    from rtctl.design.pipeline import design_schedule
    from rtctl.sim.run import session_report
    from rtctl.sim.session import run_lockstep

    sets, controller = _sets(kind, tau_s, variant, truth)
    cfg = load_config(None, sets)
    sched = design_schedule(cfg)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d)
        run_lockstep(cfg, sched, p, controller=controller)
        rep = session_report(p, p / "controller.mcap", p / "truth.mcap")[0]
    return kind, tau_s, variant, float(rep["truth_rms_error_m"]), str(rep.get("state", ""))


def table(rows: list[tuple], truth: str) -> str:
    out = [f"Truth RMS error (µm), lockstep, default scenario, plant_sim.truth = {truth}", "",
           "| kind | latency (µs) | " + " | ".join(VARIANTS) + " |",
           "|---|---|" + "---|" * len(VARIANTS)]
    by = {(k, t, v): e for k, t, v, e, _ in rows}
    for kind in sorted({r[0] for r in rows}, reverse=True):
        for tau in sorted({r[1] for r in rows if r[0] == kind}):
            cells = [f"{by[(kind, tau, v)] * 1e6:.3f}" if (kind, tau, v) in by else "—"
                     for v in VARIANTS]
            out.append(f"| {kind} | {tau * 1e6:g} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def figure(rows: list[tuple], truth: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = sorted({r[0] for r in rows}, reverse=True)
    fig, axes = plt.subplots(1, len(kinds), figsize=(5.5 * len(kinds), 4), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        for v in VARIANTS:
            pts = sorted((t, e) for k, t, vv, e, _ in rows if k == kind and vv == v)
            if pts:
                ax.plot([t * 1e6 for t, _ in pts], [e * 1e6 for _, e in pts], "o-", label=v)
        ax.set_yscale("log")
        ax.set_xlabel(f"{kind} latency (µs)")
        ax.set_ylabel("truth RMS error (µm)")
        ax.set_title(f"{kind} latency, truth = {truth}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truth", default="design-model", choices=("design-model", "independent"))
    ap.add_argument("--kind", nargs="+", default=["sensor", "command"],
                    choices=("sensor", "command"))
    ap.add_argument("--latencies-us", nargs="+", type=float, default=list(DEFAULT_US))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="figure path (default "
                    "docs/figures/latency_<truth>.png)")
    a = ap.parse_args(argv)
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    work = [(k, us * 1e-6, v, a.truth) for k in a.kind for us in a.latencies_us
            for v in VARIANTS]
    with ProcessPoolExecutor(max_workers=max(1, a.jobs)) as ex:
        rows = list(ex.map(run_one, work))
    print(table(rows, a.truth))
    root = Path(__file__).resolve().parents[1]
    out = a.out or root / "docs" / "figures" / f"latency_{a.truth}.png"
    figure(rows, a.truth, out)
    print(f"\nfigure: {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
