"""The one place that builds the emulator's truth from a Config (`plant_sim.truth`).

- "independent" (default): `plant_sim.physics.independent_truth` — the transducer written
  from the paper apart from rtctl.model (docs/paper_reproduction.md, "Two implementations
  check each other"), in the magnetic state `plant_sim.initial_state`.
- "design-model": `TruthPlant(truth_parameters(cfg))` — the design model refined (finer HEM
  quadrature, more elements, substeps); ~2.8x faster, for sweeps. Same initial states
  (rtctl.model's `HEM.initial`).

Both have the step interface the node, the truth log and `play_schedule` use: `rest_state`,
`step`, `amplifier_status`, `output_on`, `tip_m`, `period_ns`, `substeps`,
`params` (a TruthParams), `latency_s`, `node_offsets_ns`, `rod.model.elements`.
"""

from __future__ import annotations

from plant_sim.params import truth_parameters
from plant_sim.physics import independent_truth
from plant_sim.physics.truth import IndependentTruth
from plant_sim.plant import TruthPlant
from rtctl.config import Config, ConfigError
from rtctl.model.hysteresis import INITIAL_STATES

TRUTHS = ("independent", "design-model")


def make_truth(cfg: Config, rate_hz: float | None = None):
    """The truth plant `plant_sim.truth` names, at loop.rate_hz or `rate_hz`."""
    kind = cfg.plant_sim.truth
    if kind == "independent":
        return independent_truth(cfg, rate_hz=rate_hz)
    if kind == "design-model":
        ps = cfg.plant_sim
        if ps.initial_state not in INITIAL_STATES:
            raise ConfigError(
                f"plant_sim.initial_state = {ps.initial_state!r} needs plant_sim.truth = "
                f"\"independent\"; the design-model truth starts in one of "
                f"{', '.join(INITIAL_STATES)}: set one of those or the independent truth")
        return TruthPlant(truth_parameters(cfg, rate_hz=rate_hz),
                          initial_state=ps.initial_state, prefield_A_per_m=ps.prefield_A_per_m)
    raise ValueError(f"plant_sim.truth = {kind!r}: use one of {', '.join(TRUTHS)}")


def truth_kind(plant) -> str:
    """"independent" or "design-model" for a plant made by `make_truth`."""
    return "independent" if isinstance(plant, IndependentTruth) else "design-model"


def initial_state_of(plant) -> str:
    """The plant's initial magnetic state (paper, demagnetized, saturated)."""
    return plant.initial_state
