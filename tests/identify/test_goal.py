"""Issue 17's goals on the independent truth (slow: ~40 s identify + four ~2 s sessions).

Truth: χ_m +9 %, M0 −8 %, b +8 %, H_c −9 %, k_L +10 %, c_D −10 % (absolute
plant_sim.truth_parameters, in a scenario file) and 0.2 µm sensor noise."""

from __future__ import annotations

import pytest

from rtctl.config import load_config
from rtctl.identify.fit import combinations
from rtctl.identify.model import ModelParams
from rtctl.identify.run import identify
from rtctl.sim.run import simulate

TRUTH = {"chi_m": 16.35, "M0": 253000.0, "b": 16200.0, "Hc": 3003.0, "kL": 1.65e7,
         "cD": 3.33e6}


@pytest.mark.slow
def test_identified_design_meets_the_goals(tmp_path):
    scen = tmp_path / "truth.toml"
    scen.write_text("[plant_sim]\nsensor_noise_m = 2e-7\n\n[plant_sim.truth_parameters]\n"
                    + "".join(f"{k} = {v!r}\n" for k, v in TRUTH.items()))
    cfg = load_config(None, [f'plant_sim.scenario="{scen}"'])
    rep = identify(cfg, tmp_path, starts=2, workers=2, bootstrap=0,
                   output=tmp_path / "identified.toml")
    assert rep["validation_rms_percent_of_stroke"] <= 1.0
    true_c = combinations(cfg, ModelParams.from_config(cfg).replace(**TRUTH))
    for name, v in rep["combinations"].items():
        assert v["lo"] <= true_c[name] <= v["hi"], (name, v, true_c[name])
    ident = load_config(tmp_path / "identified.toml", [f'plant_sim.scenario="{scen}"'])
    limits = {"nonlinear-open": 0.5e-6, "nonlinear-lqg": 0.3e-6}
    for ctrl, limit in limits.items():
        r = simulate(ident, ctrl, tmp_path / "sim")
        assert r["final_state"] == "DONE"
        assert r["truth_rms_error_m"] <= limit, (ctrl, r["truth_rms_error_m"])
    table1 = simulate(cfg, "nonlinear-open", tmp_path / "sim")
    assert table1["truth_rms_error_m"] > 1e-6           # what the identification bought
