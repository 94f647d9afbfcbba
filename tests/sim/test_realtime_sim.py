"""`rtctl sim --realtime`: two processes on the bus this machine has (here python-can-remote
on 127.0.0.1, since there is no SocketCAN)."""

import json

import pytest

from rtctl.cli import main
from tests.reliability.realtime import JITTER_FAULTS

pytestmark = pytest.mark.realtime


def test_realtime_sim_runs_both_processes_and_reports(tmp_path, capsys):
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    args = ["sim", "--realtime", "--json", "--quiet", "--log", str(tmp_path),
            "--duration", "0.4", "--set", "loop.rate_hz=500", "--set", "reference.rpm=600",
            "--set", "plant_sim.hysteresis_points=32", "--set", "design.delay_s=0.002",
            "--set", "safety.innovation_limit_m=1e-4"]
    assert main(args) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["mode"] == "realtime" and r["bus"].startswith(("remote ws://127.0.0.1",
                                                           "socketcan"))
    # whichever way it ended: no limit violated, every cycle recorded, both logs measured
    assert r["limit_violations"] == 0 and r["truth_rms_error_m"] is not None
    assert r["missing_cycles"] == 0 and r["dropped_records"] == 0
    assert r["overruns"] >= 0                      # counted, never asserted to be zero
    # then the outcome's own: the schedule ran to its end, or a fault that timing explains
    if r["final_state"] == "DONE":
        assert not r["faults"], r["faults"]
        assert r["cycles"] > 0.4 * 500              # the whole schedule (0.4 s at 500 Hz)
        assert {"from": "RUNNING", "to": "DONE", "cause": "schedule complete"} in [
            {k: t[k] for k in ("from", "to", "cause")} for t in r["transitions"]]
    else:
        assert r["final_state"] == "FAULT" and r["faults"], r
        for fault in r["faults"]:
            assert fault["code"] and not fault["code"] & ~int(JITTER_FAULTS), fault
    print(f"realtime sim: {r['final_state']}, {r['cycles']} cycles, {r['faults']}")
    folder = tmp_path / r["log_dir"].split("/")[-1]
    assert (folder / "controller.mcap").is_file() and (folder / "truth.mcap").is_file()
    assert (folder / "report.png").is_file()
