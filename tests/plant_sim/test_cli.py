"""`plant-sim` commands: configuration errors (78), schedule errors (65), bus errors (69),
open-loop reports, serve stopping cleanly on SIGTERM."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from plant_sim.cli import main
from plant_sim.truthlog import read_truth
from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import save_schedule

from .conftest import short_config


@pytest.fixture(scope="module")
def schedule_file(tmp_path_factory):
    """The short scenario's schedule with reference.sync = "time" pinned: these tests count
    its steps (an orbit schedule, the default angle sync, is played at its nominal speed:
    `test_open_loop_plays_an_orbit_schedule_as_the_loop_does`)."""
    path = tmp_path_factory.mktemp("sched") / "short.npz"
    save_schedule(design_schedule(short_config("reference.sync=time")), path)
    return path


@pytest.mark.parametrize("bad, message", [
    ("plant_sim.faults=['melt@0.1']", "unknown fault kind 'melt'"),
    ("plant_sim.faults=['sensor_stop at 0.1']", "malformed"),
    ("plant_sim.faults=['sensor_stop@0.1:-1']", "duration"),
    ("plant_sim.sensor_noise_m=-1e-9", "sensor_noise_m"),
    ("plant_sim.mismatch.kL=-1", "factor must be > 0"),
    ("plant_sim.drift.YM_per_s=0.01", "drift.YM_per_s: unknown key; allowed: M0_per_s"),
    ("plant_sim.bogus=1", "unknown key plant_sim.bogus"),
])
def test_bad_configuration_exits_78_with_a_clear_message(bad, message, schedule_file, capsys):
    assert main(["open-loop", "--schedule", str(schedule_file), "--set", bad]) == 78
    err = capsys.readouterr().err
    assert "configuration error" in err and message in err
    assert main(["serve", "--interface", "virtual", "--channel", "x", "--no-log",
                 "--set", bad]) == 78


def test_bad_schedule_exits_65(tmp_path, capsys):
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a schedule")
    assert main(["open-loop", "--schedule", str(broken)]) == 65
    assert "schedule error" in capsys.readouterr().err
    assert main(["open-loop", "--schedule", str(tmp_path / "missing.npz")]) == 65


def test_unavailable_bus_exits_69(capsys):
    assert main(["serve", "--interface", "no_such_interface", "--channel", "x",
                 "--no-log"]) == 69
    assert "cannot open CAN bus" in capsys.readouterr().err


def test_open_loop_json_report_and_truth_log(schedule_file, tmp_path, capsys):
    args = ["open-loop", "--schedule", str(schedule_file), "--json", "--log", str(tmp_path)]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 120 and out["substeps"] == 8
    assert out["truth_rms_error_m"] < 0.5e-6 and out["truth_max_error_m"] < 1e-6
    assert 0.5 < out["peak_current_A"] < 3.0
    rec = read_truth(out["truth_log"])
    assert rec.size == 120 * 8
    assert np.sqrt(np.mean(rec["tip_m"] ** 2)) > 10e-6
    assert main(["open-loop", "--schedule", str(schedule_file), "--json",
                 "--set", "plant_sim.mismatch.chi_m=1.1"]) == 0
    off = json.loads(capsys.readouterr().out)
    assert off["truth_rms_error_m"] > 10 * out["truth_rms_error_m"]


def test_open_loop_plays_an_orbit_schedule_as_the_loop_does(tmp_path, capsys):
    """An orbit schedule (the default sync) played open loop at its nominal speed, from the
    index at t = 0 through its ramp-out, against the truth judged by angle: the truth error is
    the lockstep session's of the loop playing the same schedule by the measured angle
    (`nonlinear-open`, an ideal spindle; two playing paths: `rtctl.runtime.angle_playback` and
    `rtctl.design.playback.nominal_series`) to 2 %, and the samples track the design's y*."""
    from rtctl.sim.run import simulate

    sets = ["reference.duration_s=0.3"]
    cfg = load_config(sets=sets)
    path = tmp_path / "orbit.schedule"
    sched = design_schedule(cfg)
    assert sched.layout == "orbit"
    save_schedule(sched, path)
    assert main(["open-loop", "--schedule", str(path), "--json",
                 *[a for s in sets for a in ("--set", s)]]) == 0
    out = json.loads(capsys.readouterr().out)
    session = simulate(cfg, "nonlinear-open", tmp_path / "logs")
    assert session["final_state"] == "DONE"
    assert out["truth_rms_error_m"] == pytest.approx(session["truth_rms_error_m"], rel=0.02)
    assert out["truth_max_error_m"] < 1e-6 and out["design_match_max_m"] < 0.5e-6
    # the play ends where the loop's ramp-out does: K = ceil((0.3 - 0.05) * 50) = 13
    # revolutions, then the ramp-out table's angle ((1 + band) ramp_s at 50 rev/s), at 2 kHz
    assert abs(out["steps"] - math.floor((13 / 50 + 0.05 * 1.02) * 2000)) <= 1


def test_open_loop_human_output(schedule_file, capsys):
    assert main(["open-loop", "--schedule", str(schedule_file)]) == 0
    assert "truth tracking error over 120 steps" in capsys.readouterr().out


def _serve(tmp_path, *extra, new_session: bool = False):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "plant_sim.cli", "serve", "--interface", "virtual",
           "--channel", "cli_test", "--log", str(tmp_path), "--json",
           "--set", "plant_sim.hysteresis_points=32",     # a light truth in real time
           "--set", "plant_sim.truth=design-model", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, start_new_session=new_session)


@pytest.mark.parametrize("sig, group", [(signal.SIGTERM, False), (signal.SIGINT, False),
                                        (signal.SIGTERM, True)])
def test_serve_stops_cleanly_on_signal_and_finishes_the_truth_log(tmp_path, sig, group):
    """Signal to serve alone, or to its whole process group (the truth writer included: it
    keeps draining until serve asks it to stop): the file holds every period."""
    proc = _serve(tmp_path, new_session=group)
    line = proc.stderr.readline()
    assert "serving on virtual:cli_test" in line
    time.sleep(0.5)
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    report = json.loads(out)
    assert report["cycles"] > 100
    truth = report["truth"]
    assert truth["complete"] and truth["periods_dropped"] == 0, truth
    periods = report["cycles"] + report["missed"]
    assert truth["periods_written"] == periods
    rec = read_truth(report["truth_log"])                  # summary and footer are there
    assert rec.size == 8 * periods
    assert truth["shared_memory"]                          # this run's ring and status...
    assert not any((Path("/dev/shm") / n).exists() for n in truth["shared_memory"])  # unlinked


def test_serve_duration(tmp_path):
    proc = _serve(tmp_path, "--duration", "0.2", "--no-log")
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    report = json.loads(out)
    assert report["cycles"] + report["missed"] == 400 and report["truth_log"] is None
