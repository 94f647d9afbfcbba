"""Per-cycle cost of the repetitive learner, against a bare table lookup in the same run.

    python tools/bench_learning.py [--cycles 200000] [--repeats 5] [--json]

Measures, on the default machining scenario (3000 rpm, 2 lobes, 2 kHz: N = 20 per period),
each cycle timed alone with perf_counter_ns:
1. bare: ``float(table[(j + 1) % n])`` (the floor of any table lookup in Python);
2. ``learner.correction(j + 1)`` then ``learner.observe(j, r, y)`` as the loop calls them, over
   the periodic window: the mean (update amortized), the median of ordinary cycles and the
   median of the one cycle per period that completes a period and runs the update;
3. the per-period update alone: the in-loop form (one N × 2N matvec) and the FFT form
   (``update_table``), and the FFT form for a long period (N = 1000, the paper's 2 Hz profile).

Shared 2-core VMs are noisy: every figure is the median over repeats; read the ratios.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace

import numpy as np

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.learning import RepetitiveLearner, learner_from_config, update_table


def _bare(table: np.ndarray, n: int, j0: int, cycles: int) -> np.ndarray:
    """Per-cycle ns of a bare lookup, each cycle timed as the learner's are."""
    out = np.empty(cycles, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(cycles):
        j = j0 + i
        t0 = clock()
        float(table[(j + 1) % n])
        out[i] = clock() - t0
    return out


def _learner(learner, r: np.ndarray, y: np.ndarray, cycles: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-cycle ns of correction(j+1) + observe(j) over the periodic window (wrapping j),
    and a mask of the cycles that completed a period (and so ran the update)."""
    d = learner.design
    first, n = d.learn_first, d.period_samples
    span = (d.learn_last - first + 1) // n * n
    corr, obs = learner.correction, learner.observe
    out = np.empty(cycles, dtype=np.int64)
    wrap = np.zeros(cycles, dtype=bool)
    clock = time.perf_counter_ns
    for i in range(cycles):
        j = first + i % span
        before = learner.updates
        t0 = clock()
        corr(j + 1)
        obs(j, r[j], y[j])
        out[i] = clock() - t0
        wrap[i] = learner.updates != before
    return out, wrap


def _update(fn, reps: int) -> float:
    t0 = time.perf_counter_ns()
    for _ in range(reps):
        fn()
    return (time.perf_counter_ns() - t0) / reps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    cfg = load_config(None, ["reference.duration_s=0.3", "reference.ramp_s=0.03"])
    sched = design_schedule(cfg)
    learner = learner_from_config(cfg, sched)
    rng = np.random.default_rng(1)
    r = np.asarray(sched.r_m, dtype=float)
    y = r - 1e-6 * np.sin(2 * np.pi * 100 * np.arange(r.size) / 2000) \
        + rng.normal(0, 2e-7, r.size)
    n = learner.design.period_samples
    table = learner.table
    half = 501                                   # a long period: N = 1000 (bench only)
    slow = replace(learner.design, period_samples=1000, q=np.ones(half),
                   learn=np.full(half, 1e9 + 1e8j), g_N_per_A_per_m=np.ones(1000),
                   g_inv=np.ones(1000), update_matrix=None)
    rng2 = np.random.default_rng(3)
    c20, e20 = rng2.normal(0, 100, n), rng2.normal(0, 1e-6, n)
    c1k, e1k = rng2.normal(0, 100, 1000), rng2.normal(0, 1e-6, 1000)
    slow_learner = RepetitiveLearner(slow)
    slow_learner.table[:] = c1k
    slow_learner.error[:] = e1k
    res: dict[str, list[float]] = {k: [] for k in (
        "bare_ns", "bare_median_ns", "learner_ns", "learner_no_update_ns",
        "learner_update_cycle_ns",
        "update_matvec_ns", "update_fft_ns", "update_n1000_ns")}
    for _ in range(a.repeats):
        bare = _bare(table, n, learner.design.learn_first, a.cycles)
        per, wrap = _learner(learner, r, y, a.cycles)
        res["bare_ns"].append(float(np.mean(bare)))
        res["bare_median_ns"].append(float(np.median(bare)))
        res["learner_ns"].append(float(np.mean(per)))
        res["learner_no_update_ns"].append(float(np.median(per[~wrap])))
        res["learner_update_cycle_ns"].append(float(np.median(per[wrap])))
        res["update_matvec_ns"].append(_update(learner._update, 20_000))
        res["update_fft_ns"].append(_update(lambda: update_table(learner.design, c20, e20),
                                            20_000))
        res["update_n1000_ns"].append(_update(slow_learner._update, 2_000))
    med = {k: statistics.median(v) for k, v in res.items()}
    med["period_samples"] = n
    med["learner_over_bare_ns"] = med["learner_ns"] - med["bare_ns"]
    if a.json:
        print(json.dumps(med, indent=2))
        return 0
    us = {k: v / 1e3 for k, v in med.items() if k.endswith("_ns")}
    print(f"bare lookup (mean)                        {us['bare_ns']:7.3f} us/cycle")
    print(f"correction + observe, mean over cycles    {us['learner_ns']:7.3f} us/cycle "
          f"(+{us['learner_over_bare_ns']:.3f} over bare; update amortized over N={n})")
    print(f"  median, cycles without the update       {us['learner_no_update_ns']:7.3f} us "
          f"(bare median {us['bare_median_ns']:.3f})")
    print(f"  median, the cycle that completes a period {us['learner_update_cycle_ns']:5.3f} us")
    print(f"per-period update, in-loop matvec, N={n:<4d} {us['update_matvec_ns']:7.3f} us")
    print(f"per-period update, FFT form,       N={n:<4d} {us['update_fft_ns']:7.3f} us")
    print(f"per-period update, FFT form,       N=1000 {us['update_n1000_ns']:7.3f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
