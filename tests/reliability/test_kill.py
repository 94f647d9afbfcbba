"""Kill tests on the realtime rig (daemon and emulator as processes on a loopback bus).

- SIGTERM at seeded points (ARMED, just after RUNNING starts, somewhere while RUNNING): exit
  0, a complete MCAP file holding every cycle, the last record at zero current.
- SIGKILL of the daemon: `rtctl log recover` keeps everything but the last flush window
  (≤ 100 ms), and the emulator's amplifier watchdog drops the current within its timeout.
- SIGKILL of the recorder: the loop faults (recorder_lost) and ramps to zero, says so, and the
  log up to the kill is recoverable.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from plant_sim.truthlog import read_truth
from rtctl.recording.reader import read_cycles
from rtctl.recording.record import LoopState
from rtctl.runtime.control_socket import send_command
from rtctl.runtime.safety import Fault
from tests.logtools.helpers import run_cli
from tests.reliability.realtime import (
    PERIOD_S,
    SETS,
    Rig,
    fault_line,
    final_counts,
    require_state,
    stop_outcome,
)
from tests.timing import within

pytestmark = pytest.mark.realtime
WATCHDOG_S = 0.05          # plant_sim.watchdog_s of the rig
FLUSH_WINDOW_S = 0.1       # what a SIGKILL may cost: log.flush_s (50 ms) + poll + slack
assert f"plant_sim.watchdog_s={WATCHDOG_S}" in SETS

RNG = np.random.default_rng(2024)
POINTS = [("armed", float(RNG.uniform(0.05, 0.4))),
          ("just_running", float(RNG.uniform(0.0, 0.02))),
          ("running", float(RNG.uniform(0.1, 1.2)))]


def _check_complete_safe_log(rig: Rig, stdout: str) -> np.ndarray:
    n = final_counts(stdout)
    log = read_cycles(rig.controller_log())
    c = log.cycles
    assert log.complete, "the MCAP file was not finished"
    assert c.size == n["written"] == n["cycles"] and n["dropped"] == 0
    assert int(np.sum(np.diff(c["cycle"]) - 1)) == int(c["overruns"][-1])   # every cycle
    assert c["current_cmd_A"][-1] == 0.0
    assert c["state"][-1] in (LoopState.DONE, LoopState.FAULT, LoopState.IDLE)
    assert np.all(np.abs(c["current_cmd_A"]) <= 3.0 * (1 + 1e-9))
    return c


@pytest.mark.parametrize("point, delay_s", POINTS, ids=[p for p, _ in POINTS])
def test_sigterm_at_seeded_points(tmp_path, remote, rt_schedule, point, delay_s):
    rig = Rig(tmp_path, remote, rt_schedule, autostart=point != "armed")
    try:
        rig.ctl.wait_for(r"IDLE -> ARMED" if point == "armed" else r"ARMED -> RUNNING", 60)
        time.sleep(delay_s)
        t_term = rig.signal(signal.SIGTERM)
        rc = rig.ctl.finish(30)
    finally:
        rig.close()
    # what must hold whichever way the session ended: exit 0, no traceback, every cycle in
    # a finished log, zero current at the end of both logs
    assert rc == 0, rig.ctl.stderr
    assert "Traceback" not in rig.ctl.stderr + rig.emu.stderr, rig.ctl.stderr + rig.emu.stderr
    c = _check_complete_safe_log(rig, rig.ctl.stdout)
    truth = read_truth(rig.truth_log())
    assert truth["current_A"][-1] == 0.0
    ev = read_cycles(rig.controller_log()).events
    # then the outcome's own asserts: stopped from the expected state within the bound, or
    # faulted first for a cause the machine's timing explains (tests.reliability.realtime)
    outcome = stop_outcome(ev, t_term, LoopState.ARMED if point == "armed"
                           else LoopState.RUNNING, c)
    end = next(e for e in ev if e.cause == "stop requested" or
               int(e.to_state) == LoopState.FAULT)
    assert int(c["state"][-1]) == int(end.to_state), (outcome, end)    # nothing after it
    after = np.abs(c[c["t_ns"] >= end.t_ns]["current_cmd_A"])
    assert np.all(np.diff(after) <= 1e-12)              # ramps down, never up
    print(f"SIGTERM {point} +{delay_s * 1e3:.0f} ms: {outcome}; {c.size} cycles, "
          f"{int(c['overruns'][-1])} overruns, exit {rc}")


def _watchdog_dropped_current(rig: Rig, t_kill_ns: int) -> None:
    truth = read_truth(rig.truth_log())
    t = truth["t_ns"]
    before = truth[t < t_kill_ns]
    assert np.any(before["current_A"] != 0.0), "the amplifier was not driven before the kill"
    assert truth["current_A"][-1] == 0.0, "the watchdog never dropped the current"
    driven = t[truth["current_A"] != 0.0]
    within((driven[-1] - t_kill_ns) * 1e-9, WATCHDOG_S + 3 * PERIOD_S,
           "amplifier current after the kill [s]")


def _recover(capsys, tmp_path, log) -> tuple[int, np.ndarray, str]:
    out = tmp_path / "recovered.mcap"
    rc, stdout, err = run_cli(["log", "recover", log, out], capsys)
    assert "Traceback" not in err and err.strip() == "", err
    back = read_cycles(out)
    assert back.complete and back.cycles.size > 0
    assert np.all(np.diff(back.cycles["cycle"]) >= 1)
    return rc, back.cycles, stdout


def _sigkill_and_recover(capsys, tmp_path, remote, rt_schedule, whole_group: bool):
    rig = Rig(tmp_path, remote, rt_schedule, new_session=whole_group)
    try:
        rig.ctl.wait_for(r"ARMED -> RUNNING", 60)
        time.sleep(0.6)
        recorder = rig.recorder_pid()
        require_state(rig.socket, "RUNNING")
        t_kill = time.monotonic_ns()
        if whole_group:                 # power cut, OOM kill of the unit: all at once
            os.killpg(rig.ctl.pid, signal.SIGKILL)
        else:
            os.kill(rig.ctl.pid, signal.SIGKILL)
        rig.ctl.finish(10)
        deadline = time.monotonic() + 10
        while os.path.exists(f"/proc/{recorder}") and time.monotonic() < deadline:
            time.sleep(0.05)            # the orphaned recorder drains and finishes the file
        time.sleep(WATCHDOG_S + 0.2)
    finally:
        rig.close()
    rc, cycles, stdout = _recover(capsys, tmp_path, rig.controller_log())
    lost_s = (t_kill - cycles["t_ns"][-1]) * 1e-9
    within(lost_s, FLUSH_WINDOW_S, "log lost before the kill [s]")
    _watchdog_dropped_current(rig, t_kill)
    return rc, lost_s, stdout


def test_sigkill_of_the_daemon(capsys, tmp_path, remote, rt_schedule):
    """The orphaned recorder notices its parent is gone and finishes the file itself."""
    rc, lost_s, out = _sigkill_and_recover(capsys, tmp_path, remote, rt_schedule, False)
    assert rc == 0, out                           # the file was complete: nothing to cut
    print(f"SIGKILL daemon: log ends {lost_s * 1e3:.1f} ms before the kill")


def test_sigkill_of_daemon_and_recorder(capsys, tmp_path, remote, rt_schedule):
    rc, lost_s, out = _sigkill_and_recover(capsys, tmp_path, remote, rt_schedule, True)
    assert rc == 3 and "cut short" in out, out     # lossy: the tail after the last flush
    print(f"SIGKILL daemon+recorder: recovered log ends {lost_s * 1e3:.1f} ms before the kill")


def test_recorder_killed_mid_run(capsys, tmp_path, remote, rt_schedule):
    rig = Rig(tmp_path, remote, rt_schedule)
    try:
        rig.ctl.wait_for(r"ARMED -> RUNNING", 60)
        time.sleep(0.4)
        recorder = rig.recorder_pid()
        require_state(rig.socket, "RUNNING")
        t_kill = time.monotonic_ns()
        os.kill(recorder, signal.SIGKILL)
        line = rig.ctl.wait_for(r"-> FAULT: ", 5)
        if "recorder_lost" not in line:
            fault_line(line)            # a timing fault just before the kill: TimingMiss
        assert line.startswith("RUNNING -> FAULT"), line
        time.sleep(0.05)
        s = send_command(rig.socket, "status")["status"]
        assert s["state"] == "FAULT" and s["faults"] & Fault.RECORDER_LOST, s
        assert s["current_A"] == 0.0 and "recorder_lost" in s["last_fault"], s
        rig.ctl.p.send_signal(signal.SIGTERM)
        rc = rig.ctl.finish(30)
        rig.emu.p.send_signal(signal.SIGTERM)
        rig.emu.finish(30)
    finally:
        rig.close()
    assert rc == 0, rig.ctl.stderr
    assert "stopped in FAULT" in rig.ctl.stdout, rig.ctl.stdout
    truth = read_truth(rig.truth_log())
    bound = t_kill + (1 / 20 + 0.01 + 3 * PERIOD_S) * 1e9    # detection + ramp_down_s
    assert truth["current_A"][-1] == 0.0 and truth["current_cmd_A"][-1] == 0.0
    driven = truth["t_ns"][truth["current_A"] != 0.0]
    assert driven.size, "the amplifier was not driven before the kill"
    within((driven[-1] - bound) * 1e-9, 0.0, "current after detection and ramp [s]")
    rc, cycles, out = _recover(capsys, tmp_path, rig.controller_log())
    assert rc == 3, out
    within((t_kill - cycles["t_ns"][-1]) * 1e-9, FLUSH_WINDOW_S, "log lost before the kill [s]")


def test_second_sigterm_while_shutting_down(tmp_path, remote, rt_schedule):
    """Ctrl-C twice, or a supervisor repeating SIGTERM: the second one, while the recorder
    drains, must not kill the daemon before it has finished (exit 0, complete log)."""
    rig = Rig(tmp_path, remote, rt_schedule)
    try:
        rig.ctl.wait_for(r"ARMED -> RUNNING", 60)
        time.sleep(0.2)
        require_state(rig.socket, "RUNNING")
        rig.signal(signal.SIGTERM)
        line = rig.ctl.wait_for(r"RUNNING -> (DONE: stop requested|FAULT)", 10)
        if "FAULT" in line:
            fault_line(line)            # a timing fault raced the signal: TimingMiss
        for _ in range(5):                   # into the shutdown: ramp, disables, drain
            time.sleep(0.01)
            if rig.ctl.p.poll() is None:
                rig.signal(signal.SIGTERM)
        rc = rig.ctl.finish(30)
    finally:
        rig.close()
    assert rc == 0, (rc, rig.ctl.stderr)
    _check_complete_safe_log(rig, rig.ctl.stdout)
