"""CPU cost of the machine effects in the independent truth (plant_sim.physics.machine).

    python tools/bench_machine_effects.py [--periods N] [--rounds R]

Steps the independent truth at the configured rate (2 kHz default) on a 100 Hz, 0 … 1.3 A
current with every effect off, each effect alone at its shop-floor magnitude, and all of them,
interleaved in rounds (shared machines: compare within a run). Prints CPU µs a period (median,
p99, mean), the real-time factor period / mean and the ratio to all-off. Goal: all effects on
at least 2× faster than real time (mean ≤ half the period).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from plant_sim.physics import independent_truth
from plant_sim.physics.truth import AmpCommand
from rtctl.config import load_config

#: Each effect at its typical magnitude (the shop-floor scenario's values).
EFFECTS = {
    "coil + voltage limit": {"coil_resistance_ohm": 2.5, "coil_inductance_H": 0.03,
                             "amplifier_voltage_limit_V": 48.0},
    "eddy lag": {"eddy_conductivity_S_per_m": 1.7e6},
    "thermal": {"coil_resistance_ohm": 2.5, "thermal_resistance_K_per_W": 2.0,
                "thermal_expansion_per_K": 12e-6, "thermal_chi_m_per_K": 3e-3,
                "thermal_a1_per_K": -3e-3, "thermal_M0_per_K": -1.2e-3},
    "cutting + holder": {"cut_specific_force_N_per_m2": 5e8, "holder_stiffness_N_per_m": 2e7,
                         "cut_overlap": 0.5},
    "delta-E": {"delta_e_per_Pa": 2e-8},
}


def all_effects() -> dict:
    out: dict = {}
    for keys in EFFECTS.values():
        out.update(keys)
    return out


def time_steps(plant, currents_A: np.ndarray) -> np.ndarray:
    """CPU ns of each step over the current sequence (process_time_ns)."""
    state = plant.rest_state(0)
    out = np.empty(currents_A.size, dtype=np.int64)
    for k, i_A in enumerate(currents_A.tolist()):
        t_ns = state.t_ns
        c0 = time.process_time_ns()
        state, _ = plant.step(state, AmpCommand(i_A, True, t_ns), t_ns)
        out[k] = time.process_time_ns() - c0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    variants = {"all off": {}, **EFFECTS, "all on": all_effects()}
    truths = {}
    for name, keys in variants.items():
        cfg = load_config(None, [f"plant_sim.{k}={v!r}" for k, v in keys.items()])
        truths[name] = independent_truth(cfg)
    period_s = truths["all off"].period_ns * 1e-9
    t = np.arange(args.periods) * period_s
    currents = 0.65 - 0.65 * np.cos(2 * np.pi * 100.0 * t)
    runs: dict = {name: [] for name in truths}
    for _ in range(args.rounds):
        for name, plant in truths.items():
            runs[name].append(time_steps(plant, currents))
    base = float(np.mean(np.concatenate(runs["all off"])))
    print(f"CPU per {period_s * 1e6:.0f} µs period, {args.periods} periods x {args.rounds} "
          "rounds (median / p99 / mean µs, real-time factor, mean vs all off):")
    for name, parts in runs.items():
        us = np.concatenate(parts) * 1e-3
        mean = float(np.mean(us))
        print(f"  {name:22s} {np.median(us):7.1f} {np.percentile(us, 99):7.1f} {mean:7.1f}"
              f"   {period_s * 1e6 / mean:5.2f}x   {mean / (base * 1e-3):5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
