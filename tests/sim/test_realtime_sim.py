"""`rtctl sim --realtime`: two processes on the bus this machine has (here python-can-remote
on 127.0.0.1, since there is no SocketCAN)."""

import json

import pytest

from rtctl.cli import main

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
    assert r["final_state"] in ("DONE", "FAULT") and r["limit_violations"] == 0
    assert r["cycles"] > 150 and r["truth_rms_error_m"] is not None
    assert r["overruns"] >= 0                      # counted, never asserted to be zero
    folder = tmp_path / r["log_dir"].split("/")[-1]
    assert (folder / "controller.mcap").is_file() and (folder / "truth.mcap").is_file()
    assert (folder / "report.png").is_file()
