"""`rtctl run` as a realtime daemon against `plant-sim serve`, each its own process, over
python-can-remote bound to 127.0.0.1 (nothing leaves loopback). Overruns are counted and
reported, never asserted to be zero on these shared machines."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from plant_sim.truthlog import read_truth
from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import save_schedule
from rtctl.recording.reader import read_cycles
from rtctl.recording.record import LoopState
from rtctl.recording.recover import recover
from rtctl.runtime.daemon import final_counts
from tests.reliability.realtime import (
    require_state,
    start_remote_server,
    stop_outcome,
    stop_process,
)
from tests.timing import timing

pytestmark = pytest.mark.realtime
SETS = ["loop.rate_hz=500", "plant_sim.truth=design-model", "plant_sim.hysteresis_points=32",
        "reference.duration_s=1.5", "reference.ramp_s=0.2", "reference.rpm=600",
        "loop.busy_wait_us=300",
        "safety.heartbeat_timeout_s=0.1", "safety.sensor_timeout_cycles=50",
        "plant_sim.watchdog_s=0.05", "safety.innovation_limit_m=1e-3", "design.delay_s=0.002",
        "safety.envelope_min_m=-1e-3", "safety.envelope_max_m=1e-3",
        # about signals and logs, not latency: an undesigned ~1 ms transport must not fault
        "safety.latency_fault_margin_s=1.0", "safety.latency_error_limit_m=1.0"]


@pytest.fixture
def remote():
    """A python-can-remote server on 127.0.0.1 at the port it bound itself and reported."""
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    proc, url = start_remote_server()
    yield url
    stop_process(proc)


@pytest.fixture
def schedule(tmp_path):
    path = tmp_path / "rt.schedule"
    save_schedule(design_schedule(load_config(sets=SETS)), path)
    return path


def _sets():
    return [a for s in SETS for a in ("--set", s)]


def _start(tmp_path, remote, schedule):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    emu = subprocess.Popen([sys.executable, "-m", "plant_sim.cli", "serve", "--interface",
                            "remote", "--channel", remote, "--log", str(tmp_path / "emu"),
                            "--json", *_sets()], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=env)
    assert "serving on" in emu.stderr.readline()
    ctl = subprocess.Popen([sys.executable, "-m", "rtctl.cli", "run", "--schedule",
                            str(schedule), "--interface", "remote", "--channel", remote,
                            "--log", str(tmp_path / "ctl"), "--autostart", "--socket",
                            str(tmp_path / "ctl.sock"), *_sets()],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    return emu, ctl


def _wait_for(proc, pattern: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if re.search(pattern, line):
            return "".join(seen)
    raise AssertionError(f"{pattern!r} not seen; output so far: {''.join(seen)}")


def test_realtime_session_sigterm_leaves_a_complete_log(tmp_path, remote, schedule):
    emu, ctl = _start(tmp_path, remote, schedule)
    try:
        _wait_for(ctl, r"ARMED -> RUNNING", 30)
        time.sleep(0.6)
        t_term = time.monotonic_ns()
        ctl.send_signal(signal.SIGTERM)
        out, err = ctl.communicate(timeout=30)
    finally:
        emu.send_signal(signal.SIGTERM)
        _, emu_err = emu.communicate(timeout=30)
    # whichever way it ended: both exit 0 without a traceback, a finished log of every cycle
    assert ctl.returncode == 0 and "Traceback" not in err, err
    assert emu.returncode == 0 and "Traceback" not in emu_err, emu_err
    counts = final_counts(out)
    assert counts is not None, out
    cycles, overruns, written, dropped = (counts[k] for k in ("cycles", "overruns", "written",
                                                              "dropped"))
    print(f"realtime 500 Hz across processes: {cycles} cycles, {overruns} overruns")
    (log,) = sorted((tmp_path / "ctl").glob("*.mcap"))
    c = read_cycles(log)
    assert c.complete and c.cycles.size == written == cycles and dropped == 0
    assert int(np.sum(np.diff(c.cycles["cycle"]) - 1)) == int(c.cycles["overruns"][-1])
    assert c.cycles["current_cmd_A"][-1] == 0.0
    lim = 3.0 * (1 + 1e-9)
    assert np.all(np.abs(c.cycles["current_cmd_A"]) <= lim)
    # then the outcome's own: stopped (RUNNING -> DONE in time) or faulted first under jitter
    outcome = stop_outcome(c.events, t_term, LoopState.RUNNING, c.cycles)
    want = LoopState.DONE if outcome == "stopped" else LoopState.FAULT
    assert int(c.cycles["state"][-1]) == want, (outcome, c.cycles["state"][-1])
    assert f"stopped in {want.name}" in out, out


def test_sigkill_recovery_keeps_all_but_the_last_flush_window(tmp_path, remote, schedule):
    emu, ctl = _start(tmp_path, remote, schedule)
    try:
        _wait_for(ctl, r"ARMED -> RUNNING", 30)
        time.sleep(0.8)
        require_state(tmp_path / "ctl.sock", "RUNNING")
        ctl.kill()
        t_kill = time.monotonic()
        ctl.communicate(timeout=10)
        time.sleep(0.3)
    finally:
        emu.send_signal(signal.SIGTERM)
        _, emu_err = emu.communicate(timeout=30)
    assert emu.returncode == 0 and "Traceback" not in emu_err, emu_err
    (log,) = sorted((tmp_path / "ctl").glob("*.mcap"))
    res = recover(log, tmp_path / "recovered.mcap")
    back = read_cycles(tmp_path / "recovered.mcap")
    assert back.complete and back.cycles.size + len(back.events) == res.messages_kept > 0
    k = back.cycles["cycle"]
    assert np.all(np.diff(k) >= 1)
    # the loop ran ~0.8 s after RUNNING; allow the flush window (0.05 s) plus start-up slack
    ran_s = (back.cycles["t_ns"][-1] - back.cycles["t_ns"][0]) * 1e-9
    timing(ran_s > 0.5, f"the recovered log covers {ran_s:.3f} s of the 0.8 s run")
    # the emulator's command watchdog dropped the current after the controller died
    truth = read_truth(next((tmp_path / "emu").glob("*.mcap")))
    last_cmd_t = truth["t_ns"][np.nonzero(truth["current_cmd_A"])[0][-1]] * 1e-9
    assert truth["current_A"][-1] == 0.0 and t_kill > 0
    assert last_cmd_t < truth["t_ns"][-1] * 1e-9
    assert Path(log).stat().st_size > 0
