"""`rtctl sim` after a session that did not end DONE: exit 0 (it ran; the report says FAULT)
with a line on stderr naming the first fault and the logs, exit 1 with --strict; everything is
written either way."""

import json
from pathlib import Path

import pytest

from rtctl.cli import main
from rtctl.commands.sim_cmd import session_failure
from rtctl.config import load_config
from rtctl.host.exitcodes import EX_FAIL

SHORT = ["--duration", "0.12", "--set", "reference.ramp_s=0.02"]
FAULTED = [*SHORT, "--set", 'plant_sim.faults=["amp_fault@0.05"]']


@pytest.mark.parametrize(("strict", "rc"), [(False, 0), (True, EX_FAIL)])
def test_a_faulted_session_says_so_and_keeps_its_report(tmp_path, capsys, strict, rc):
    argv = ["sim", "--json", "--quiet", "--log", str(tmp_path), *FAULTED]
    assert main([*argv, "--strict"] if strict else argv) == rc
    out = capsys.readouterr()
    r = json.loads(out.out)
    assert r["final_state"] == "FAULT" and r["faults"]
    assert "ended in FAULT, not DONE" in out.err and r["log_dir"] in out.err
    assert r["faults"][0]["kind"] in out.err
    folder = Path(r["log_dir"])
    assert json.loads((folder / "report.json").read_text())["final_state"] == "FAULT"
    assert (folder / "controller.mcap").is_file() and (folder / "truth.mcap").is_file()


def test_a_done_session_exits_0_and_says_nothing_more_even_strict(tmp_path, capsys):
    assert main(["sim", "--quiet", "--strict", "--log", str(tmp_path), *SHORT]) == 0
    out = capsys.readouterr()
    assert "final state DONE" in out.out and out.err == ""


def test_the_realtime_hint_names_the_realtime_scenario_only_when_free_running():
    r = {"final_state": "FAULT", "faults": [{"kind": "sensor_timeout", "t_s": 1000.09}],
         "log_dir": "/logs/x", "transitions": [{"to": "ARMED", "t_s": 999.99},
                                               {"to": "RUNNING", "t_s": 1000.0}]}
    free = load_config(None, [])
    synced = load_config(None, ['plant_sim.scenario="realtime"'])
    assert "--scenario realtime" in session_failure(r, free, realtime=True)
    assert "--scenario realtime" not in session_failure(r, synced, realtime=True)
    assert "--scenario realtime" not in session_failure(r, free, realtime=False)
    assert "sensor_timeout 0.090 s after START" in session_failure(r, free, realtime=False)
    assert "sensor_timeout before START" in session_failure({**r, "transitions": []}, free,
                                                            realtime=False)
    assert session_failure({**r, "final_state": "DONE"}, free, realtime=True) == ""
