"""Excitation within the limits; the fit on synthetic data from a known truth; refusals."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.identify.excitation import (
    ENVELOPE_MARGIN,
    ExcitationError,
    check_excitation,
    design_excitation,
)
from rtctl.identify.fit import FitError, combinations, fit, make_problem
from rtctl.identify.model import ModelParams, ResponseModel

#: The issue's truth: 8–10 % offsets on six parameters.
OFFSETS = {"chi_m": 1.09, "M0": 0.92, "b": 1.08, "Hc": 0.91, "kL": 1.10, "cD": 0.90}


@pytest.mark.parametrize("sets", [(), ("actuator.current_limit_A=1.2",),
                                  ("safety.envelope_max_m=80e-6", "actuator.M0=3.2e5"),
                                  ("loop.rate_hz=1000",)])
def test_the_excitation_respects_current_slew_and_envelope(sets):
    cfg = load_config(None, list(sets))
    exc = design_excitation(cfg, duration_scale=0.3)
    u, act = exc.u_A_per_m, cfg.actuator
    assert u[0] == 0.0 and abs(u[-1]) < 1e-9
    assert np.max(np.abs(u)) <= act.current_limit_A * act.turns_per_m
    assert np.max(np.abs(np.diff(u))) / cfg.dt_s <= act.slew_limit_A_per_s * act.turns_per_m
    y = check_excitation(cfg, exc)
    assert ENVELOPE_MARGIN * y.max() <= cfg.safety.envelope_max_m
    names = [s.name for s in exc.segments]
    assert names[0] == "major" and names[-1] == "validation" and "band" in names
    assert [s.validation for s in exc.segments].count(True) == 1
    assert all(a.stop <= b.start for a, b in zip(exc.segments[:-1], exc.segments[1:],
                                                 strict=True))


def test_an_envelope_too_narrow_for_any_excitation_is_refused():
    cfg = load_config(None, ["safety.envelope_min_m=-1e-6"])
    with pytest.raises(ExcitationError, match="envelope"):
        design_excitation(cfg)


def _synthetic(offsets, noise_m=2e-7, seed=5):
    cfg = load_config(None, [])
    exc = design_excitation(cfg, duration_scale=0.35)
    p0 = ModelParams.from_config(cfg)
    truth = p0.replace(**{k: getattr(p0, k) * f for k, f in offsets.items()})
    y = ResponseModel(cfg, exc.u_A_per_m, substeps=8, hc_points=256).tip_m(truth)
    y = y + noise_m * np.random.default_rng(seed).standard_normal(y.size)
    val = np.zeros(y.size, dtype=bool)
    for s in exc.segments:
        val[s.start:s.stop] |= s.validation
    return cfg, exc, truth, y, val


def test_the_fit_finds_the_identifiable_combinations_of_a_known_truth():
    """Synthetic data from a finer model (256 H_c nodes, 8 substeps) with 0.2 µm noise: the
    combinations of the truth lie in their 95 % intervals, the validation residual is the
    noise (≤ 1 % of the stroke by far). Each combination within 4 of its standard deviations
    (a 95 % interval misses 1 in 20 by design; 4 σ fails for a wrong σ or a real bias, by
    chance ~1e-4 per combination)."""
    cfg, exc, truth, y, val = _synthetic(OFFSETS)
    res = fit(make_problem(cfg, exc.u_A_per_m, y, ~val), starts=2, workers=1)
    true_c = combinations(cfg, truth)
    for name, v in res.combos.items():
        assert abs(v["value"] - true_c[name]) <= 4.0 * v["std"], (name, v, true_c[name])
    for name in ("chi_m/M0", "stroke_gain_m", "rod_corner_per_s"):    # the sharp ones
        assert res.combos[name]["std"] < 0.01 * abs(true_c[name])
    y_fit = ResponseModel(cfg, exc.u_A_per_m).tip_m(res.params)
    r = (y_fit - y)[val]
    assert np.sqrt(np.mean(r * r)) < 0.3e-6                 # noise 0.2 µm
    assert np.sqrt(np.mean(r * r)) < 0.01 * np.ptp(y)
    assert abs(res.sigma_m - 2e-7) < 0.3e-7
    assert all(s.status > 0 for s in res.starts)


def test_a_parameter_beyond_the_bounds_is_refused():
    cfg, exc, _, y, val = _synthetic({"chi_m": 2.2, "MR": 0.4}, noise_m=0.0)
    with pytest.raises(FitError, match="bound"):
        fit(make_problem(cfg, exc.u_A_per_m, y, ~val), starts=1, workers=1)
