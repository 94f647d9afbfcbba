"""plant_sim.truth_parameters: absolute Table 1 values of the truth, whatever the design says;
mismatch factors of the other keys stay relative to the design."""

from __future__ import annotations

import pytest

from plant_sim.params import truth_parameters
from rtctl.config import ConfigError, load_config

ABSOLUTE = {"kL": 1.65e7, "cD": 4.0e6, "chi_m": 16.2, "Hc": 3600.0, "b": 1.6e4, "M0": 3.0e5,
            "a1": 1.4e-4, "cL": 0.0}


def _truth(sets):
    return truth_parameters(load_config(None, sets))


@pytest.mark.parametrize("design", [(), ("plant.kL=1.2e7", "plant.cD=3.0e6",
                                         "hysteresis.chi_m=12", "hysteresis.Hc=3000",
                                         "hysteresis.b=1.3e4", "actuator.M0=2.5e5",
                                         "actuator.a1=1.6e-4", "plant.cL=900")])
def test_absolute_values_are_the_truths_whatever_the_design_says(design):
    sets = list(design) + [f"plant_sim.truth_parameters.{k}={v!r}" for k, v in ABSOLUTE.items()]
    p = _truth(sets)
    got = {"kL": p.plant.kL, "cD": p.plant.cD, "chi_m": p.hysteresis.chi_m,
           "Hc": p.hysteresis.Hc, "b": p.hysteresis.b, "M0": p.M0_A_per_m, "a1": p.a1,
           "cL": p.plant.cL}
    assert got == ABSOLUTE


def test_mismatch_of_other_keys_stays_relative_to_the_design():
    sets = ["plant.kL=1.2e7", "plant.YM=2.5e10", "plant_sim.truth_parameters.kL=1.7e7",
            "plant_sim.mismatch.YM=1.1", "plant_sim.mismatch.MR=0.9", "hysteresis.MR=40000"]
    p = _truth(sets)
    assert p.plant.kL == 1.7e7
    assert p.plant.YM == pytest.approx(1.1 * 2.5e10, rel=1e-15)
    assert p.hysteresis.MR == pytest.approx(0.9 * 40000, rel=1e-15)


def test_untouched_keys_are_the_designs():
    d = load_config(None, ["plant.mL=0.5"])
    p = _truth(["plant.mL=0.5", "plant_sim.truth_parameters.kL=1.7e7"])
    assert p.plant.mL == 0.5
    assert p.hysteresis == d.hysteresis
    assert (p.a1, p.M0_A_per_m) == (d.actuator.a1, d.actuator.M0)


def test_a_key_cannot_have_both():
    with pytest.raises(ConfigError, match="both"):
        _truth(["plant_sim.truth_parameters.kL=1.7e7", "plant_sim.mismatch.kL=1.1"])


def test_the_independent_truth_runs_on_absolute_parameters():
    from plant_sim.truth_factory import make_truth
    cfg = load_config(None, ["plant_sim.truth_parameters.kL=1.7e7",
                             "plant_sim.truth_parameters.M0=3.0e5"])
    plant = make_truth(cfg)
    assert plant.params.plant.kL == 1.7e7
    assert plant.params.M0_A_per_m == 3.0e5
