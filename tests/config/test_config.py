"""Configuration: defaults, overrides, validation and the CLI's exit code 78."""

import tomllib

import pytest

from rtctl.cli import main
from rtctl.config import (
    ConfigError,
    config_to_toml,
    default_config,
    load_config,
    model_hash,
)


def test_defaults_are_table1_and_the_machining_scenario():
    c = default_config()
    assert (c.plant.kL, c.plant.cL, c.plant.mL) == (1.5e7, 1.5e3, 0.47)
    assert (c.plant.YM, c.plant.A, c.plant.L, c.plant.cD) == (3.0e10, 5.0e-4, 0.1, 3.7e6)
    assert c.plant.rho == 9250.0
    assert (c.hysteresis.b, c.hysteresis.Hc, c.hysteresis.c) == (1.5e4, 3.3e3, 0.65)
    assert (c.hysteresis.MR, c.hysteresis.chi_m) == (3.7e4, 15.0)
    assert (c.actuator.a1, c.actuator.M0, c.actuator.turns_per_m) == (1.5e-4, 2.75e5, 1e4)
    assert (c.reference.rpm, c.reference.lobes, c.reference.stroke_m) == (3000.0, 2, 100e-6)
    assert c.loop.rate_hz == 2000.0


def test_set_parses_toml_values_and_nested_keys():
    c = load_config(sets=["loop.rate_hz=1000", "can.fd=true", "can.channel=bus7",
                          'log.dir="out dir"', "plant_sim.mismatch.kL=1.1",
                          'plant_sim.faults=["sensor_stop@0.1:0.05", "amp_fault@0.2"]',
                          "reference.harmonics=[[2, 0.1, 0.0]]"])
    assert c.loop.rate_hz == 1000.0 and isinstance(c.loop.rate_hz, float)
    assert c.can.fd is True and c.can.channel == "bus7" and c.log.dir == "out dir"
    assert c.plant_sim.mismatch == {"kL": 1.1}
    assert c.plant_sim.faults == ["sensor_stop@0.1:0.05", "amp_fault@0.2"]
    assert c.reference.harmonics == [[2, 0.1, 0.0]]


def test_file_then_set_override(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[plant]\nkL = 2.0e7\n[plant_sim.mismatch]\nchi_m = 0.9\n")
    c = load_config(f, ["plant.cL=10"])
    assert c.plant.kL == 2.0e7 and c.plant.cL == 10.0
    assert c.plant_sim.mismatch == {"chi_m": 0.9}


@pytest.mark.parametrize("item, words", [
    ("plant.kL=-1", ["plant.kL", "-1", "> 0"]),
    ("plant.nope=1", ["plant.nope", "allowed"]),
    ("nosection.x=1", ["nosection", "allowed"]),
    ("loop.rate_hz=fast", ["loop.rate_hz", "fast", "float"]),
    ("actuator.force_law=cubic", ["actuator.force_law", "cubic", "quadratic"]),
    ("plant_sim.sensor_noise_m=-1e-6", ["plant_sim.sensor_noise_m", ">= 0"]),
    ('plant_sim.faults=["warp@1"]', ["warp", "unknown fault kind"]),
    ('plant_sim.faults=["sensor_stop"]', ["sensor_stop", "malformed"]),
    ("plant_sim.mismatch.zz=1.1", ["plant_sim.mismatch.zz", "allowed"]),
    ("plant_sim.mismatch.kL=0", ["plant_sim.mismatch.kL", "> 0"]),
    ("plant.elements=2.5", ["plant.elements", "int"]),
    ("loop.rate_hz=5000", ["loop.rate_hz", "can.fd"]),
])
def test_bad_values_are_rejected_with_key_value_and_rule(item, words):
    with pytest.raises(ConfigError) as e:
        load_config(sets=[item])
    for w in words:
        assert w in str(e.value)


def test_bad_toml_file_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nkL = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_config_show_round_trips_and_cli_exit_code(capsys, tmp_path):
    assert main(["config", "show", "--set", "plant_sim.mismatch.kL=1.2"]) == 0
    text = capsys.readouterr().out
    f = tmp_path / "shown.toml"
    f.write_text(text)
    again = load_config(f)
    assert again == load_config(sets=["plant_sim.mismatch.kL=1.2"])
    assert tomllib.loads(config_to_toml(again))["plant_sim"]["mismatch"]["kL"] == 1.2
    assert main(["config", "show", "--set", "plant.kL=-5"]) == 78
    err = capsys.readouterr().err
    assert "plant.kL" in err and "-5" in err


def test_model_hash_tracks_model_sections_only():
    base = default_config()
    assert model_hash(base) == model_hash(load_config(sets=["log.dir=elsewhere"]))
    assert model_hash(base) != model_hash(load_config(sets=["plant.kL=1.6e7"]))
    assert model_hash(base) != model_hash(load_config(sets=["loop.rate_hz=1000"]))
