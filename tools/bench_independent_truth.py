"""Benchmark and open-loop accuracy of the independent truth against the design-model truth.

    python tools/bench_independent_truth.py [--periods N] [--no-accuracy] [--set key=value ...]

1. Speed: lockstep at the configured rate (2 kHz default), CPU time a control period of
   `plant_sim.physics.IndependentTruth.step` and of `plant_sim.plant.TruthPlant.step`, in the
   same run, interleaved in rounds (the machines are shared: the ratio is what to compare).
   Goal: ≤ 250 µs a 500 µs period (2× faster than real time). The HEM alone, same run:
   `SampledHEM.apply` (turning-point memory) against `RelaySampledHEM.apply` (one stored
   orientation a hysteron, the bookkeeping it replaced) on the truth's fields of that sine.
2. Accuracy: the default schedule (rtctl design on the configuration), designed from the
   paper's initial state (design.initial_state, default) and from the demagnetized one,
   played open loop into the independent truth from each initial magnetic state and both
   readings of Eq. 7, and into the design-model truth (paper / demagnetized): truth RMS and
   max error against r(t) at every substep node.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from plant_sim.openloop import play_schedule, truth_tracking
from plant_sim.params import truth_parameters
from plant_sim.physics import independent_truth
from plant_sim.physics.hem_relay import RelaySampledHEM
from plant_sim.physics.truth import AmpCommand
from plant_sim.plant import TruthPlant
from plant_sim.truth_factory import make_truth
from rtctl.config import load_config


def time_steps(plant, currents_A: np.ndarray) -> np.ndarray:
    """CPU ns of each step over the current sequence (process_time_ns, one step each)."""
    state = plant.rest_state(0)
    out = np.empty(currents_A.size, dtype=np.int64)
    for k, i_A in enumerate(currents_A.tolist()):
        t_ns = state.t_ns
        c0 = time.process_time_ns()
        state, _ = plant.step(state, AmpCommand(i_A, True, t_ns), t_ns)
        out[k] = time.process_time_ns() - c0
    return out


def speed(cfg, periods: int, rounds: int = 3) -> dict:
    """Median/p99 CPU µs a period of both truths on a 100 Hz, ±1.3 A sine (2 lobes at 3000 rpm)."""
    truths = {"independent": independent_truth(cfg),
              "design-model": TruthPlant(truth_parameters(cfg))}
    period_s = truths["design-model"].period_ns * 1e-9
    t = np.arange(periods) * period_s
    currents = 0.65 + 0.65 * np.sin(2 * np.pi * 100.0 * t)
    samples = {name: [] for name in truths}
    for _ in range(rounds):
        for name, plant in truths.items():
            samples[name].append(time_steps(plant, currents))
    res = {}
    for name, runs in samples.items():
        us = np.concatenate(runs) * 1e-3
        res[name] = {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
                     "mean_us": float(np.mean(us))}
    res["period_us"] = period_s * 1e6
    return res


def hem_speed(truth, fields_A_per_m: np.ndarray, rounds: int = 3) -> dict:
    """Median/mean CPU µs a period of the truth's SampledHEM.apply and of the per-hysteron
    relays (same hysterons) on the same fields (periods × instants), interleaved; and
    whether their up-counts agree exactly."""
    fast = truth.hem
    slow = RelaySampledHEM.like(fast)
    samples = {"turning points": [], "relays": []}
    P = {}
    for _ in range(rounds):
        for name, hem in (("turning points", fast), ("relays", slow)):
            st = hem.initial("paper", truth.prefield_A_per_m)
            us = np.empty(len(fields_A_per_m))
            out = []
            for k, H in enumerate(fields_A_per_m):
                c0 = time.process_time_ns()
                p, st = hem.apply(st, H)
                us[k] = (time.process_time_ns() - c0) * 1e-3
                out.append(p)
            samples[name].append(us)
            P[name] = np.concatenate(out)
    res = {name: {"median_us": float(np.median(np.concatenate(r))),
                  "mean_us": float(np.mean(np.concatenate(r)))} for name, r in samples.items()}
    res["equal"] = bool(np.array_equal(P["turning points"], P["relays"]))
    return res


def truth_fields(truth, currents_A: np.ndarray) -> list[np.ndarray]:
    """The field values the truth's HEM sees each period on the current sequence (A/m)."""
    seen = []
    apply = truth.hem.apply

    def spy(st, H):
        seen.append(np.array(H, dtype=float))
        return apply(st, H)

    truth.hem.apply = spy
    try:
        state = truth.rest_state(0)
        for i_A in currents_A.tolist():
            state, _ = truth.step(state, AmpCommand(i_A, True, state.t_ns), state.t_ns)
    finally:
        del truth.hem.apply
    return seen


def accuracy(cfg) -> dict:
    """Open-loop truth error of the default schedule in each truth variant (µm), for the
    design started in the paper's state (design.initial_state, the default) and demagnetized:
    {design state: {truth variant: (rms, max)}}."""
    from rtctl.design.pipeline import design_schedule
    out = {}
    for design_state in ("paper", "demagnetized"):
        dcfg = dataclasses.replace(cfg, design=dataclasses.replace(
            cfg.design, initial_state=design_state))
        sched = design_schedule(dcfg)
        u, turns = sched.u_star_A_per_m, cfg.actuator.turns_per_m
        variants = {}
        for init in ("paper", "demagnetized"):
            tcfg = dataclasses.replace(cfg, plant_sim=dataclasses.replace(
                cfg.plant_sim, truth="design-model", initial_state=init))
            variants[f"design-model/{init}"] = make_truth(tcfg)
        for reading in ("dHc", "dlnHc"):
            for init in ("paper", "demagnetized", "saturated"):
                variants[f"independent/{init}/{reading}"] = independent_truth(
                    cfg, initial_state=init, coercive_reading=reading)
        out[design_state] = {}
        for name, plant in variants.items():
            m = truth_tracking(play_schedule(plant, u, turns), sched)
            out[design_state][name] = (m["truth_rms_error_m"] * 1e6,
                                       m["truth_max_error_m"] * 1e6)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=2000)
    ap.add_argument("--no-accuracy", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    cfg = load_config(None, args.set)
    sp = speed(cfg, args.periods)
    print(f"CPU per {sp['period_us']:.0f} µs period (median / p99 / mean µs):")
    for name in ("independent", "design-model"):
        r = sp[name]
        print(f"  {name:14s} {r['median_us']:8.1f} {r['p99_us']:8.1f} {r['mean_us']:8.1f}"
              f"   real-time factor {sp['period_us'] / r['mean_us']:.2f}x")
    print(f"  ratio independent/design-model (median): "
          f"{sp['independent']['median_us'] / sp['design-model']['median_us']:.2f}")
    truth = independent_truth(cfg)
    t = np.arange(args.periods) * sp["period_us"] * 1e-6
    fields = truth_fields(truth, 0.65 + 0.65 * np.sin(2 * np.pi * 100.0 * t))
    hs = hem_speed(truth, fields)
    print(f"HEM alone, CPU per period ({fields[0].size} fields; median / mean µs), "
          f"up-counts equal: {hs['equal']}")
    for name in ("turning points", "relays"):
        print(f"  {name:14s} {hs[name]['median_us']:8.1f} {hs[name]['mean_us']:8.1f}")
    if not args.no_accuracy:
        print("open-loop default schedule, truth error against r(t) (RMS / max µm), by the "
              "design's initial state:")
        for design_state, rows in accuracy(cfg).items():
            print(f"  design.initial_state = {design_state}")
            for name, (rms, mx) in rows.items():
                print(f"    {name:32s} {rms:7.3f} {mx:7.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
