"""The design's initial magnetic state (design.initial_state): the paper's pre-field."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.physics.hem import ExactHEM
from rtctl.config import load_config
from rtctl.model.hysteresis import HEM
from rtctl.model.transducer import SampledTransducer

PREFIELD_A_PER_M = 30e3          # current_limit_A × turns_per_m of the defaults (3 A × 1e4)


def _table1(cfg):
    h = cfg.hysteresis
    return h.chi_m, h.MR, h.Hc, h.c, h.b


@pytest.mark.parametrize("kind", ["paper", "saturated"])
def test_remanence_matches_the_independent_exact_hem(kind):
    """After the pre-field the design HEM (64² quantile quadrature) holds the remanence the
    exact Everett-function HEM of plant_sim.physics holds, within 1 % of the major loop's
    irreversible range 2 M_R (the tolerance at which the two implementations' loops agree)."""
    cfg = load_config(None, [])
    design = HEM.from_config(cfg.hysteresis)
    exact = ExactHEM(*_table1(cfg))
    ours = design.magnetization(design.initial(kind, PREFIELD_A_PER_M))
    theirs = exact.magnetization(exact.initial(kind, PREFIELD_A_PER_M))
    assert theirs > 0.2 * cfg.hysteresis.MR                 # a real remanence, not ~0
    assert abs(ours - theirs) <= 0.01 * 2 * cfg.hysteresis.MR


@pytest.mark.parametrize("kind", ["paper", "demagnetized", "saturated"])
def test_every_initial_state_starts_at_rest(kind):
    """The remanence is absorbed in M0 (the paper, after Eq. 8): M = M0 and F = 0 at H = 0,
    so zero field leaves the rod at rest."""
    cfg = load_config(None, [f"design.initial_state={kind}"])
    model = SampledTransducer.from_config(cfg)
    resp = model.respond(np.zeros(20))
    assert np.all(resp.M_A_per_m == cfg.actuator.M0)
    assert np.all(resp.force_N == 0.0) and np.all(resp.y_m == 0.0)


def test_the_paper_state_rises_on_the_recoil_curve():
    """From the remanent state a rise switches fewer variants up than from the demagnetized
    state (the pre-field already switched them): a smaller irreversible gain (measured at
    +5 kA/m: 0.3 against 1.2 kA/m)."""
    cfg = load_config(None, [])
    gain = {}
    for kind in ("paper", "demagnetized"):
        model = SampledTransducer.from_config(cfg, initial_state=kind)
        M, _ = model.magnetization(np.array([0.0, 5e3]))
        gain[kind] = M[1] - M[0]
    irreversible = {k: g - cfg.hysteresis.chi_m * 5e3 for k, g in gain.items()}
    assert 0.0 <= irreversible["paper"] < 0.5 * irreversible["demagnetized"]


def test_the_prefield_key_sets_the_prefield():
    """design.prefield_A_per_m = 0 is current limit × turns; a huge one saturates."""
    cfg0 = load_config(None, [])
    big = load_config(None, ["design.prefield_A_per_m=1e8"])
    same = load_config(None, [f"design.prefield_A_per_m={PREFIELD_A_PER_M}"])
    sat = load_config(None, ["design.initial_state=saturated"])
    rem = {name: SampledTransducer.from_config(c).remanence_A_per_m
           for name, c in (("default", cfg0), ("big", big), ("same", same), ("sat", sat))}
    assert rem["default"] == rem["same"] < rem["big"]
    assert rem["big"] == pytest.approx(rem["sat"], rel=0.01)
