"""Every number finite, every wire-bound value within its DBC signal, cross-key rules at load.

Issue 13, defect 3: `inf` was accepted for limits (only NaN was refused), and a current limit
above what the CurrentCommand frame carries passed the loader and raised inside the loop's
encoder. Each case here was accepted by the loader before the fix.
"""

import dataclasses

import pytest

from rtctl.cli import main
from rtctl.config import Config, ConfigError, load_config
from rtctl.config.checks import wire_bounds
from rtctl.protocol import (
    AmplifierMode,
    build_current_command,
    load_dbc,
    load_protocol,
)


def _keys_of_type(kind: type) -> list[str]:
    out = []
    for sec in dataclasses.fields(Config):
        inst = sec.default_factory()
        for f in dataclasses.fields(inst):
            if type(getattr(inst, f.name)) is kind:
                out.append(f"{sec.name}.{f.name}")
    return out


FLOAT_KEYS = _keys_of_type(float)


def _refused(item: str) -> str:
    with pytest.raises(ConfigError) as e:
        load_config(sets=[item])
    return str(e.value)


def test_every_float_key_is_covered():
    annotated = [f"{sec.name}.{f.name}" for sec in dataclasses.fields(Config)
                 for f in dataclasses.fields(sec.default_factory()) if f.type == "float"]
    assert FLOAT_KEYS == annotated and "actuator.current_limit_A" in FLOAT_KEYS


@pytest.mark.parametrize("key", FLOAT_KEYS)
@pytest.mark.parametrize("text", ["inf", "-inf", "nan"])
def test_no_float_key_takes_a_non_finite_value(key, text):
    msg = _refused(f"{key}={text}")
    assert key in msg and text in msg and "finite" in msg


@pytest.mark.parametrize("item, key", [
    ("plant_sim.mismatch.kL=inf", "plant_sim.mismatch.kL"),
    ("plant_sim.mismatch.chi_m=nan", "plant_sim.mismatch.chi_m"),
    ("plant_sim.drift.M0_per_s=-inf", "plant_sim.drift.M0_per_s"),
    ("plant_sim.disturbance.force_N=inf", "plant_sim.disturbance.force_N"),
    ("plant_sim.disturbance.start_s=nan", "plant_sim.disturbance.start_s"),
    ("reference.harmonics=[[2, inf, 0.0]]", "reference.harmonics"),
    ("reference.harmonics=[[2, 0.1, nan]]", "reference.harmonics"),
    ('plant_sim.faults=["sensor_stop@1e999"]', "plant_sim.faults"),
    ('plant_sim.faults=["sensor_stop@0.1:1e999"]', "plant_sim.faults"),
])
def test_numbers_inside_lists_and_tables_are_checked_one_by_one(item, key):
    msg = _refused(item)
    assert key in msg and "finite" in msg


def test_a_fault_without_duration_is_still_open_ended():
    cfg = load_config(sets=['plant_sim.faults=["sensor_stop@0.1"]'])
    assert cfg.plant_sim.faults == ["sensor_stop@0.1"]


def _dbc_range(message: str, signal: str) -> tuple[int, int]:
    sig = load_dbc().get_message_by_name(message).get_signal_by_name(signal)
    return int(sig.minimum), int(sig.maximum)


@pytest.mark.parametrize("fd", [False, True])
def test_the_largest_accepted_current_limit_is_what_the_command_frame_carries(fd):
    lo_uA, hi_uA = _dbc_range("CurrentCommand_FD" if fd else "CurrentCommand", "current_uA")
    limit_A = min(-lo_uA, hi_uA) * 1e-6
    sets = [f"can.fd={'true' if fd else 'false'}"]
    cfg = load_config(sets=[*sets, f"actuator.current_limit_A={limit_A!r}"])
    protocol = load_protocol(fd=fd)
    stamp = {"command_time_us": 0} if fd else {}
    for current_A in (cfg.actuator.current_limit_A, -cfg.actuator.current_limit_A):
        build_current_command(protocol, current_A, enable=True, mode=AmplifierMode.CURRENT,
                              counter=0, **stamp)
    above = limit_A + 1e-6              # one wire step (1 µA) more
    with pytest.raises(ValueError):
        build_current_command(protocol, above, enable=True, mode=AmplifierMode.CURRENT,
                              counter=0, **stamp)
    msg = _refused_with(sets, f"actuator.current_limit_A={above!r}")
    assert "actuator.current_limit_A" in msg and repr(above) in msg
    assert f"{limit_A:g}" in msg and "CurrentCommand.current_uA" in msg


def _refused_with(sets: list[str], item: str) -> str:
    with pytest.raises(ConfigError) as e:
        load_config(sets=[*sets, item])
    return str(e.value)


@pytest.mark.parametrize("key, sign", [("safety.envelope_max_m", 1),
                                       ("safety.envelope_min_m", -1)])
def test_the_envelope_must_fit_the_position_signal(key, sign):
    lo_nm, hi_nm = _dbc_range("TipPosition", "position_nm")
    edge_m = (hi_nm if sign > 0 else lo_nm) * 1e-9
    other = "safety.envelope_min_m=-3e-3" if sign > 0 else "safety.envelope_max_m=3e-3"
    load_config(sets=[other, f"{key}={edge_m!r}"])
    beyond = edge_m * 1.01
    msg = _refused_with([other], f"{key}={beyond!r}")
    assert key in msg and repr(beyond) in msg and "TipPosition.position_nm" in msg


def test_wire_bounds_are_read_from_the_dbc():
    lo_uA, hi_uA = _dbc_range("CurrentCommand", "current_uA")
    b = wire_bounds()["actuator.current_limit_A"]
    assert b.hi_si == pytest.approx(min(-lo_uA, hi_uA) * 1e-6, rel=1e-15)


def test_arbitration_ids_must_be_distinct():
    msg = _refused("can.control_id=0x110")
    assert "can." in msg and "distinct" in msg


@pytest.mark.parametrize("sets, words", [
    (["can.bitrate=125000"], ["loop.rate_hz", "can.bitrate = 125000", "bus"]),
    (["can.fd=true", "can.data_bitrate=1000000", "loop.rate_hz=10000"],
     ["loop.rate_hz", "can.data_bitrate", "bus"]),
])
def test_the_loop_rate_must_fit_on_the_bus(sets, words):
    msg = _refused_with(sets[:-1], sets[-1])
    for w in words:
        assert w in msg


@pytest.mark.parametrize("sets, words", [
    (["reference.rpm=40000"], ["reference.rpm", "loop.rate_hz / 2"]),
    (["reference.harmonics=[[10, 0.1, 0.0]]"], ["harmonic order 10", "loop.rate_hz / 2"]),
    (["reference.kind=paper", "loop.rate_hz=100", "reference.frequency_hz=50"],
     ["reference.frequency_hz = 50.0", "50 Hz"]),
    (["safety.envelope_min_m=1e-4", "safety.envelope_max_m=1e-4"],
     ["safety.envelope_min_m", "safety.envelope_max_m"]),
])
def test_cross_key_rules_are_refused_at_load(sets, words):
    msg = _refused_with(sets[:-1], sets[-1])
    for w in words:
        assert w in msg


def test_cli_exit_78_names_key_value_and_range(capsys):
    assert main(["config", "show", "--set", "actuator.current_limit_A=inf"]) == 78
    err = capsys.readouterr().err
    assert "actuator.current_limit_A" in err and "inf" in err and "> 0" in err
    assert main(["config", "show", "--set", "actuator.current_limit_A=30"]) == 78
    err = capsys.readouterr().err
    assert "30" in err and "25" in err


@pytest.mark.parametrize("key", ["plant_sim.watchdog_s", "safety.heartbeat_timeout_s",
                                 "safety.ramp_down_s"])
def test_timeouts_are_bounded_so_their_nanoseconds_stay_finite(key):
    # 1e300 s passed the loader and made the emulator's watchdog int(round(1e309)) raise.
    msg = _refused(f"{key}=1e300")
    assert key in msg and "<=" in msg


@pytest.mark.parametrize("item, key", [
    # each passed the loader before and then raised inside the design or the emulator
    ("actuator.M0=0", "actuator.M0"),                 # ZeroDivisionError in the LQG design
    ("hysteresis.chi_m=0", "hysteresis.chi_m"),       # ZeroDivisionError in the LQG design
    ("actuator.a1=0", "actuator.a1"),
    ("plant_sim.drift.M0_per_s=1e300", "plant_sim.drift.M0_per_s"),   # NaN tip position
    ("plant_sim.mismatch.kL=1e300", "plant_sim.mismatch.kL"),
    ('plant_sim.faults=["sensor_stop@1e300:1e300"]', "plant_sim.faults"),  # OverflowError
])
def test_values_that_crashed_later_are_refused_at_load(item, key):
    assert key in _refused(item)
