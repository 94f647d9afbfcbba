"""The fit's response model against the design model, closed forms and its degeneracy."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.identify.model import (
    ModelParams,
    ResponseModel,
    fine_field,
    initial_thresholds,
    monotone_runs,
    thresholds,
)
from rtctl.model.hysteresis import HEM
from rtctl.model.transducer import SampledTransducer


def _u(cfg, seconds=0.1, seed=3):
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, cfg.dt_s)
    u = 11e3 * np.sin(2 * np.pi * 30 * t) * np.exp(-t / 0.06) + 2e3 * np.sin(2 * np.pi * 210 * t)
    u += 500.0 * rng.standard_normal(t.size)
    u[0] = 0.0
    return u


@pytest.mark.parametrize("sets", [(), ("plant.kL=2e7", "hysteresis.b=12000", "hysteresis.c=0.5",
                                       "actuator.M0=3e5", "design.initial_state=demagnetized"),
                                  ("loop.rate_hz=5000", "can.fd=true",
                                   "design.initial_state=saturated")])
def test_equals_the_design_model_at_one_substep(sets):
    """substeps = 1 is the design's sampled transducer (force linear within a sample); the
    only difference is the design's 256² staircase in H_I (≈ 0.03 µm at 128 points)."""
    cfg = load_config(None, ["hysteresis.points=256", *sets])
    u = _u(cfg)
    y_design = SampledTransducer.from_config(cfg).respond(u).y_m
    y = ResponseModel(cfg, u, substeps=1, hc_points=256).tip_m(ModelParams.from_config(cfg))
    stroke = np.ptp(y_design)
    assert stroke > 30e-6
    assert np.max(np.abs(y - y_design)) < 2e-3 * stroke


def test_thresholds_are_the_relays_switching_rule():
    """The monotone-in-H_I threshold equals the relay kernel (Eq. 5) applied hysteron by
    hysteron (rtctl.model's reference_step) over a random history."""
    hem = HEM(15.0, 37e3, 3300.0, 0.65, 15e3, 64)
    rng = np.random.default_rng(7)
    H = np.cumsum(rng.normal(0, 3e3, 200))
    nodes = hem.Hc_nodes_A_per_m
    h = thresholds(H, nodes, initial_thresholds(nodes, "demagnetized", 0.0),
                   monotone_runs(H, 0.0))
    xi = hem.demagnetized().xi
    Hc = hem.Hc_flat.reshape(64, 64)
    HI = hem.HI_flat.reshape(64, 64)
    for k in range(H.size):
        xi = hem.reference_step(xi, H[k])
        expect = np.where(HI > h[k][:, None], 1, -1)
        on_edge = np.isclose(HI, h[k][:, None], atol=1e-6)
        assert np.all((xi.reshape(Hc.shape) == expect) | on_edge)


def test_fine_field_ramps_linearly():
    u = np.array([0.0, 4.0, -4.0])
    assert np.allclose(fine_field(u, 4, "linear"), [0, 1, 2, 3, 4, 2, 0, -2, -4])
    assert np.allclose(fine_field(u, 2, "zero"), [0, 0, 4, 4, -4])     # u_k held over period k


@pytest.mark.parametrize("s", [0.9, 1.12])
def test_scaling_dM_M0_and_a1_leaves_the_tip_unchanged(s):
    """(χ_m, M_R, M0, a1) → (s χ_m, s M_R, s M0, a1/s²): the same force (the reason a1 is
    fixed in the fit)."""
    cfg = load_config(None, [])
    rm = ResponseModel(cfg, _u(cfg))
    p = ModelParams.from_config(cfg)
    q = p.replace(chi_m=s * p.chi_m, MR=s * p.MR, M0=s * p.M0, a1=p.a1 / s ** 2)
    assert np.allclose(rm.tip_m(q), rm.tip_m(p), rtol=0, atol=1e-12)


def test_static_gain_is_the_closed_form():
    """A slow ramp: the tip is a1 A L (M² − M0²) / (Y A + kL L) with M from the model."""
    cfg = load_config(None, ["plant.kL=2.5e7"])
    u = np.linspace(0.0, 12e3, 4001)
    rm = ResponseModel(cfg, u, substeps=1)
    p = ModelParams.from_config(cfg)
    M = rm.magnetization(p)
    pl = cfg.plant
    y_static = p.a1 * pl.A * pl.L * (M * M - p.M0 ** 2) / (pl.YM * pl.A + p.kL * pl.L)
    assert np.max(np.abs(rm.tip_m(p)[-200:] - y_static[-200:])) < 2e-3 * y_static[-1]
