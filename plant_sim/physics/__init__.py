"""An independent truth: the transducer of the paper written apart from rtctl.model.

Nothing here imports rtctl.model or rtctl.design (a test checks the modules loaded); only
the configuration (rtctl.config), the amplifier states (rtctl.protocol) and the truth
parameters (plant_sim.params, itself configuration only).

- `hem.ExactHEM` — Eqs. 5–7 integrated exactly as a Preisach integral (Everett function,
  turning-point memory): no hysteron staircase; the reference of the tests.
- `hem_sampled.SampledHEM` — the same density by 2·2¹⁶ quasi-random hysterons: the fast one.
- `rod.PeriodRod` — the FE rod (Eqs. 9–19, Appendix) assembled by quadrature of the basis
  functions, exact for a force quadratic in time on each substep; `rod.solve_ivp_reference`.
- `truth.IndependentTruth` — amplifier, coil, HEM, quadratic force, rod: the step interface of
  plant_sim.plant.TruthPlant.
- `independent_truth(cfg)` — build it from a Config (see docs/independent_truth.md).
"""

from __future__ import annotations

from plant_sim.params import truth_parameters
from plant_sim.physics.machine import machine_params
from plant_sim.physics.truth import IndependentTruth


def independent_truth(cfg, rate_hz: float | None = None, **options) -> IndependentTruth:
    """The independent truth for a Config: `truth_parameters(cfg)` (Table 1 × mismatch,
    drifts, disturbance, resolution) in the magnetic state `plant_sim.initial_state` after
    the pre-field `plant_sim.prefield_A_per_m` (0: current limit × turns) with Eq. 7 read as
    `plant_sim.coercive_reading`; `options` override (initial_state, coercive_reading,
    hem_method, log2_hysterons, prefield_A_per_m)."""
    ps = cfg.plant_sim
    prefield = float(getattr(ps, "prefield_A_per_m", 0.0))
    opts = {"initial_state": getattr(ps, "initial_state", "paper"),
            "coercive_reading": getattr(ps, "coercive_reading", "dHc"),
            "prefield_A_per_m": prefield if prefield > 0.0 else None,
            "machine": machine_params(cfg)}
    opts.update(options)
    return IndependentTruth(truth_parameters(cfg, rate_hz=rate_hz), **opts)


__all__ = ["IndependentTruth", "independent_truth"]
