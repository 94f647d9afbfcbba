"""Scenarios: built-in names and user files, the layering order, refusals with file, line
and exit code, and the scenario's name in `rtctl sim` and `rtctl inspect` reports."""

import json
import tomllib
from importlib import resources

import pytest

from rtctl.cli import main
from rtctl.config import ConfigError, config_to_dict, default_config, load_config
from rtctl.config.scenario import (
    ScenarioNotFound,
    builtin_scenarios,
    key_line,
    resolve_scenario,
)
from rtctl.host.exitcodes import EX_CONFIG, EX_NOINPUT


def _builtin_toml(name: str) -> dict:
    res = resources.files("rtctl.config").joinpath("scenarios", f"{name}.toml")
    return tomllib.loads(res.read_text(encoding="utf-8"))


def _leaves(d: dict, prefix: tuple = ()) -> dict:
    """{(section, key, ...): value} of a nested dict's non-dict values."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_leaves(v, prefix + (k,)))
        else:
            out[prefix + (k,)] = v
    return out


def _get(cfg_dict: dict, path: tuple):
    node = cfg_dict
    for p in path:
        node = node[p]
    return node


# ----------------------------------------------------------------------- resolution
def test_builtin_scenarios_are_shipped_and_named():
    names = builtin_scenarios()
    assert "default" in names and "shop-floor" in names
    assert resolve_scenario("shop-floor").name == "shop-floor"


def test_default_scenario_is_the_defaults():
    got = config_to_dict(load_config(None, ["plant_sim.scenario=default"]))
    assert got == config_to_dict(default_config())
    assert load_config().plant_sim.scenario == "default"


@pytest.mark.parametrize("name", ["shop-floor", "realtime"])
def test_builtin_scenario_by_name_applies_every_key_of_its_file(name):
    want = _leaves(_builtin_toml(name))
    assert want, f"{name}.toml sets no key"
    cfg = config_to_dict(load_config(None, [f'plant_sim.scenario="{name}"']))
    for path, value in want.items():
        assert _get(cfg, path) == pytest.approx(value), ".".join(path)
    assert cfg["plant_sim"]["scenario"] == name


def test_shop_floor_has_noise_latency_mismatch_drift_and_disturbance():
    ps = load_config(None, ['plant_sim.scenario="shop-floor"']).plant_sim
    d = default_config().plant_sim
    assert ps.sensor_noise_m > d.sensor_noise_m and ps.sensor_latency_s > d.sensor_latency_s
    assert {"chi_m", "M0", "kL", "cD"} <= set(ps.mismatch)
    assert all(0.9 <= f <= 1.1 and f != 1.0 for f in ps.mismatch.values())   # a few %
    assert ps.drift and ps.disturbance


def test_the_realtime_scenario_rides_through_what_its_look_ahead_covers():
    """A controller stall the amplifier plays through (actuator.lookahead_cycles periods) is
    neither a sensor timeout nor an overrun-streak fault, and the emulated amplifier's
    watchdog does not cut it short: every limit reaches as far."""
    cfg = load_config(None, ['plant_sim.scenario="realtime"'])
    reach = cfg.actuator.lookahead_cycles
    assert reach > default_config().safety.max_overrun_streak
    assert cfg.safety.sensor_timeout_cycles >= reach
    assert cfg.safety.max_overrun_streak == reach
    assert cfg.plant_sim.watchdog_s > reach / cfg.loop.rate_hz     # the emulated amplifier's
    # the amplifier's status, every status period, is not expected more often than the
    # samples: its timeout covers the sensor's plus one status period
    silent_s = cfg.safety.sensor_timeout_cycles / cfg.loop.rate_hz
    assert cfg.safety.heartbeat_timeout_s >= silent_s + 1.0 / cfg.plant_sim.status_rate_hz


def test_scenario_by_path_and_its_name_is_the_path(tmp_path):
    p = tmp_path / "bench.toml"
    p.write_text("[plant_sim]\nsensor_noise_m = 3e-8\n[loop]\nrate_hz = 1000\n")
    cfg = load_config(None, [f"plant_sim.scenario={json.dumps(str(p))}"])
    assert cfg.plant_sim.sensor_noise_m == 3e-8 and cfg.loop.rate_hz == 1000.0
    assert cfg.plant_sim.scenario == str(p)


# ----------------------------------------------------------------------- layering
def _layers(tmp_path):
    scen = tmp_path / "scen.toml"
    scen.write_text("[plant_sim]\nsensor_noise_m = 1e-7\nsensor_latency_s = 1e-4\n"
                    "seed = 5\n")
    conf = tmp_path / "conf.toml"
    conf.write_text("[plant_sim]\nsensor_noise_m = 2e-7\nsensor_latency_s = 2e-4\n")
    return scen, conf


def test_layering_defaults_scenario_config_set(tmp_path):
    scen, conf = _layers(tmp_path)
    s = f"plant_sim.scenario={json.dumps(str(scen))}"
    only = load_config(None, [s]).plant_sim
    assert (only.sensor_noise_m, only.sensor_latency_s, only.seed) == (1e-7, 1e-4, 5)
    over = load_config(conf, [s]).plant_sim        # the file beats the scenario ...
    assert (over.sensor_noise_m, over.sensor_latency_s) == (2e-7, 2e-4)
    assert over.seed == 5                          # ... where it says something
    top = load_config(conf, [s, "plant_sim.sensor_noise_m=3e-7"]).plant_sim
    assert (top.sensor_noise_m, top.sensor_latency_s, top.seed) == (3e-7, 2e-4, 5)
    assert load_config(conf, []).plant_sim.seed == default_config().plant_sim.seed


def test_config_file_may_name_its_scenario_and_an_override_wins(tmp_path):
    scen, _ = _layers(tmp_path)
    conf = tmp_path / "builds-on.toml"
    conf.write_text(f"[plant_sim]\nscenario = {json.dumps(str(scen))}\nsensor_latency_s = 0\n")
    cfg = load_config(conf).plant_sim
    assert (cfg.sensor_noise_m, cfg.sensor_latency_s, cfg.scenario) == (1e-7, 0.0, str(scen))
    other = load_config(conf, ['plant_sim.scenario="default"']).plant_sim
    assert other.sensor_noise_m == default_config().plant_sim.sensor_noise_m
    assert other.sensor_latency_s == 0.0 and other.scenario == "default"


def test_cli_order_scenario_config_set(tmp_path, capsys):
    scen, conf = _layers(tmp_path)
    assert main(["config", "show", "--scenario", str(scen), "--config", str(conf),
                 "--set", "plant_sim.sensor_latency_s=3e-4"]) == 0
    ps = tomllib.loads(capsys.readouterr().out)["plant_sim"]
    assert (ps["sensor_noise_m"], ps["sensor_latency_s"], ps["seed"]) == (2e-7, 3e-4, 5)
    assert ps["scenario"] == str(scen)


def test_config_show_output_loads_back_to_the_same_configuration(tmp_path, capsys):
    assert main(["config", "show", "--scenario", "shop-floor"]) == 0
    saved = tmp_path / "effective.toml"
    saved.write_text(capsys.readouterr().out)
    assert load_config(saved) == load_config(None, ['plant_sim.scenario="shop-floor"'])


@pytest.mark.parametrize("prog, argv", [
    ("rtctl", ["design", "--out", "{tmp}/s.schedule"]),
    ("rtctl", ["sweep", "--vary", "plant_sim.mismatch.kL=0.9:1.1", "--samples", "1",
               "--log", "{tmp}"]),
    ("rtctl", ["run", "--schedule", "{tmp}/s.schedule"]),
    ("rtctl", ["sim", "--log", "{tmp}"]),
    ("plant-sim", ["serve", "--duration", "0.01", "--no-log"]),
    ("plant-sim", ["open-loop", "--schedule", "{tmp}/s.schedule"]),
])
def test_every_command_with_config_options_reads_the_scenario(tmp_path, capsys, prog, argv):
    """A missing scenario file stops each command before any work (exit 66), and an unknown
    name is a configuration error (78): the option is read, not only accepted."""
    from plant_sim.cli import main as plant_sim_main

    run = main if prog == "rtctl" else plant_sim_main
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    missing = tmp_path / "missing.toml"
    assert run([*argv, "--scenario", str(missing)]) == EX_NOINPUT
    assert str(missing) in capsys.readouterr().err
    assert run([*argv, "--scenario", "no-such-scenario"]) == EX_CONFIG
    assert "no-such-scenario" in capsys.readouterr().err


# ----------------------------------------------------------------------- refusals
def test_unknown_name_lists_the_builtin_ones(capsys):
    assert main(["config", "show", "--scenario", "shopfloor"]) == EX_CONFIG
    err = capsys.readouterr().err
    assert "shopfloor" in err and all(n in err for n in builtin_scenarios())


def test_missing_file_is_exit_66(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioNotFound):
        resolve_scenario(str(missing))
    assert main(["config", "show", "--scenario", str(missing)]) == EX_NOINPUT
    assert str(missing) in capsys.readouterr().err
    assert main(["config", "show", "--scenario", str(tmp_path) + "/"]) == EX_NOINPUT


@pytest.mark.parametrize("body, line, words", [
    ("# noise\n[plant_sim]\nseed = 2\nsensor_noise_m = -1e-7\n", 4, "sensor_noise_m"),
    ("[plant_sim]\nseed = 2\n\n[plant_sim.mismatch]\nkL = 50\n", 5, "mismatch.kL"),
    ("[loop]\nrate_hz = 2000\n[plant_sim]\nnoise = 1\n", 4, "unknown key plant_sim.noise"),
    ("[plant_sim]\nseed = 1\n[nosuch]\nx = 1\n", 3, "unknown section [nosuch]"),
    ("[plant_sim]\nseed = = 1\n", 2, "not valid TOML"),
    ("[plant_sim]\nscenario = \"default\"\n", 2, "cannot build on another scenario"),
])
def test_bad_file_names_file_line_and_reason(tmp_path, capsys, body, line, words):
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(ConfigError) as e:
        load_config(None, [f"plant_sim.scenario={json.dumps(str(p))}"])
    assert not isinstance(e.value, ScenarioNotFound)
    msg = str(e.value)
    assert str(p) in msg and words in msg and f"line {line}" in msg, msg
    assert main(["config", "show", "--scenario", str(p)]) == EX_CONFIG
    assert f"line {line}" in capsys.readouterr().err


def test_key_line_follows_tables_and_dotted_keys():
    text = "a = 1\n[plant_sim]\nseed = 2 # x\nmismatch.kL = 1.1\n[plant_sim.drift]\nM0_per_s = 0\n"
    assert key_line(text, ["plant_sim", "seed"]) == 3
    assert key_line(text, ["plant_sim", "mismatch", "kL"]) == 4
    assert key_line(text, ["plant_sim", "drift", "M0_per_s"]) == 6
    assert key_line(text, ["plant_sim", "drift"]) == 5
    assert key_line(text, ["loop", "rate_hz"]) is None


# ----------------------------------------------------------------------- sessions
def test_short_shop_floor_session_is_done_and_reports_its_scenario(tmp_path, capsys):
    argv = ["sim", "--scenario", "shop-floor", "--duration", "0.15", "--json", "--quiet",
            "--log", str(tmp_path)]
    assert main(argv) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["final_state"] == "DONE" and r["scenario"] == "shop-floor"
    on_disk = json.loads((tmp_path / r["log_dir"].split("/")[-1] / "report.json").read_text())
    assert on_disk["scenario"] == "shop-floor"
    assert main(["inspect", "--json", r["log_dir"]]) == 0
    assert json.loads(capsys.readouterr().out)["scenario"] == "shop-floor"
    assert main(["inspect", r["log_dir"]]) == 0
    assert "scenario     shop-floor" in capsys.readouterr().out


def test_compare_table_names_the_scenario_and_the_settled_revolutions(capsys):
    from rtctl.commands.sim_cmd import SETTLED_REVOLUTION, print_compare

    revs = [5e-6] * (SETTLED_REVOLUTION - 1) + [2e-6, 3e-6, 1e-6]
    base = {"truth_rms_error_m": 4e-6, "truth_max_error_m": 9e-6, "measured_rms_error_m": 1e-6,
            "peak_current_A": 1.5, "final_state": "DONE", "scenario": "shop-floor"}
    print_compare({"long": {**base, "revolution_rms_error_m": revs},
                   "short": {**base, "revolution_rms_error_m": revs[:SETTLED_REVOLUTION - 1]}})
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "scenario shop-floor"
    long_row, short_row = lines[2].split(), lines[3].split()
    assert long_row[3] == f"{max(revs[SETTLED_REVOLUTION - 1:]) * 1e6:.3f}"
    assert short_row[3] == "-"


def test_config_sets_order_scenario_options_sets_extra(tmp_path):
    """What rtctl sweep hands its workers: --scenario first (a --set of the key wins), then
    a command's options, the --set items, then options that beat --set."""
    import argparse

    from rtctl.host.cli import config_sets

    args = argparse.Namespace(scenario="shop-floor", sets=["plant_sim.seed=7"], config=None)
    sets = config_sets(args, extra=["plant_sim.seed=9"], options=["plant_sim.seed=3"])
    assert sets == ['plant_sim.scenario="shop-floor"', "plant_sim.seed=3", "plant_sim.seed=7",
                    "plant_sim.seed=9"]
    cfg = load_config(None, sets)
    assert cfg.plant_sim.scenario == "shop-floor" and cfg.plant_sim.seed == 9
    shop = load_config(None, ['plant_sim.scenario="shop-floor"'])
    assert cfg.plant_sim.mismatch == shop.plant_sim.mismatch
    assert config_sets(argparse.Namespace(scenario=None, sets=["a.b=1"])) == ["a.b=1"]


@pytest.mark.slow
def test_shop_floor_learning_holds_the_part_within_1_um_from_revolution_20(tmp_path):
    """Issue 16's goal on the scenario as shipped (the machine around the rod, the spindle,
    the part by angle; the holder and the cut compensated as commissioned, ~5 % off)."""
    from rtctl.config import load_config
    from rtctl.sim.run import simulate

    cfg = load_config(sets=['plant_sim.scenario="shop-floor"', "reference.duration_s=0.8"])
    r = simulate(cfg, "nonlinear-lqg-learning", tmp_path)
    revs = r["revolution_rms_error_m"]
    assert r["final_state"] == "DONE" and len(revs) >= 30
    assert max(revs[19:]) <= 1e-6
