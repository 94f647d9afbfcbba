"""The spindle's and the truth's new keys: accepted in range, refused with the key's name."""

import pytest

from rtctl.config import ConfigError, load_config, parse_fault


def test_spindle_step_is_a_value_fault():
    assert parse_fault("spindle_step@0.3:0.01") == ("spindle_step", 0.3, 0.01)
    assert parse_fault("spindle_step@0:-0.02") == ("spindle_step", 0.0, -0.02)
    for bad in ("spindle_step@0.3", "spindle_step@0.3:0", "spindle_step@0.3:0.9",
                "spindle_step@-1:0.01"):
        with pytest.raises(ConfigError, match="spindle_step@start_s:relative"):
            parse_fault(bad)


def test_truth_parameters_are_absolute_and_exclusive_with_mismatch():
    cfg = load_config(sets=["plant_sim.truth_parameters.kL=1.6e7",
                            "plant_sim.truth_parameters.cD=0"])
    assert cfg.plant_sim.truth_parameters == {"kL": 1.6e7, "cD": 0.0}
    with pytest.raises(ConfigError, match="truth_parameters.kL = 0"):
        load_config(sets=["plant_sim.truth_parameters.kL=0"])
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(sets=["plant_sim.truth_parameters.stiffness=1"])
    with pytest.raises(ConfigError, match="not both"):
        load_config(sets=["plant_sim.truth_parameters.kL=1.6e7", "plant_sim.mismatch.kL=1.1"])


@pytest.mark.parametrize("key, bad", [("plant_sim.encoder_counts", "2"),
                                      ("plant_sim.spindle_speed_error", "0.9"),
                                      ("plant_sim.spindle_runout_m", "-1e-6"),
                                      ("reference.sync", "\"spindle\""),
                                      ("reference.rpm_band", "0.7")])
def test_spindle_keys_out_of_range_are_refused_by_name(key, bad):
    with pytest.raises(ConfigError, match=key.split(".")[1]):
        load_config(sets=[f"{key}={bad}"])


def test_the_classic_angle_frame_counts_in_the_bus_load():
    """2 kHz classic carries the SpindleAngle frame (80 %); 3 kHz does not fit by angle,
    though it fits by time (85 %)."""
    load_config(sets=['reference.sync="angle"', "loop.rate_hz=2000"])
    load_config(sets=['reference.sync="time"', "loop.rate_hz=3000"])   # by time: no angle frame
    with pytest.raises(ConfigError, match="SpindleAngle"):
        load_config(sets=["loop.rate_hz=3000"])                         # the default: by angle
    with pytest.raises(ConfigError, match="SpindleAngle"):
        load_config(sets=['reference.sync="angle"', "loop.rate_hz=3000"])
    load_config(sets=['reference.sync="angle"', "loop.rate_hz=3000", "can.fd=true"])
