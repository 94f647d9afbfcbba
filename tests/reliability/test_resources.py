"""Resources: a full disk under the log, and a CPU hog plus a frozen loop (SIGSTOP) beside a
realtime session. Overruns are counted, never asserted to be zero on these shared VMs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rtctl.recording.reader import read_cycles
from rtctl.recording.record import LoopState
from rtctl.runtime.safety import Fault
from tests.reliability.realtime import PERIOD_S, Rig, fault_line, final_counts, require_state
from tests.timing import within

pytestmark = pytest.mark.realtime


@pytest.fixture
def small_disk(tmp_path):
    """A 200 kB tmpfs, filled up to the last ~24 kB (root only; skipped elsewhere)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip() or r.returncode}")
    try:
        st = os.statvfs(mnt)
        free = st.f_bavail * st.f_frsize
        (mnt / "filler").write_bytes(b"\0" * max(0, free - 24 * 1024))
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_disk_full_is_reported_and_the_loop_runs_on(tmp_path, remote, rt_schedule,
                                                    small_disk):
    # a stall of the shared machine must not pass for an effect of the disk: no innovation check
    rig = Rig(tmp_path, remote, rt_schedule, log_dir=small_disk / "logs",
              sets=("safety.innovation_limit_m=1.0", "safety.latency_fault_margin_s=1.0",
                    "safety.latency_error_limit_m=1.0"))
    try:
        rig.ctl.wait_for(r"ARMED -> RUNNING", 60)
        line = rig.ctl.wait_for(r"recorder error: .*No space left on device", 10)
        assert "the loop keeps running" in line
        status = require_state(rig.socket, "RUNNING")
        assert "No space left on device" in status["recorder_error"]
        end = rig.ctl.wait_for(r"RUNNING -> (DONE: schedule complete|FAULT)", 10)
        if "FAULT" in end:
            fault_line(end)         # a timing fault: TimingMiss; any other: the disk did it
        rig.ctl.p.send_signal(signal.SIGTERM)
        rc = rig.ctl.finish(30)
    finally:
        rig.close()
    out = rig.ctl.stdout
    assert rc == 0, rig.ctl.stderr
    assert "-> FAULT" not in out, out                    # the loop was not affected
    assert "stopped in DONE" in out and "the log is incomplete" in out, out
    n = final_counts(out)
    assert n["dropped"] == 0 and n["written"] < n["cycles"]


def _hog(seconds: float) -> subprocess.Popen:
    code = f"import time\nt = time.monotonic() + {seconds!r}\nwhile time.monotonic() < t:\n    pass"
    return subprocess.Popen([sys.executable, "-c", code])


def test_cpu_hog_and_a_frozen_loop_trip_the_overrun_streak(tmp_path, remote, rt_schedule):
    """Two spinning processes (seeded length) beside the loop; in the middle the daemon is
    stopped for 50 ms (SIGSTOP/SIGCONT): 25 missed deadlines at 500 Hz, a streak well over
    max_overrun_streak = 2, so the loop must fault (at the latest then) and ramp to zero;
    every missed deadline is counted."""
    rng = np.random.default_rng(31)
    hog_s = float(rng.uniform(0.6, 1.0))
    rig = Rig(tmp_path, remote, rt_schedule, sets=("safety.max_overrun_streak=2",),
              emulator_sets=("plant_sim.watchdog_s=0.5",))
    hogs: list[subprocess.Popen] = []
    try:
        rig.ctl.wait_for(r"ARMED -> RUNNING", 60)
        time.sleep(0.1)
        hogs = [_hog(hog_s) for _ in range(os.cpu_count() or 2)]
        time.sleep(hog_s / 3)
        t_stop = rig.signal(signal.SIGSTOP)
        time.sleep(0.05)
        rig.signal(signal.SIGCONT)
        line = rig.ctl.wait_for(r"-> FAULT: ", 10)
        if "overrun_streak" not in line:
            fault_line(line)        # another timing fault tripped first: TimingMiss
        assert line.startswith("RUNNING -> FAULT"), line
        for h in hogs:
            h.wait(10)
        rig.ctl.p.send_signal(signal.SIGTERM)
        rc = rig.ctl.finish(30)
    finally:
        for h in hogs:
            if h.poll() is None:
                h.kill()
                h.wait(5)
        rig.close()
    assert rc == 0, rig.ctl.stderr
    n = final_counts(rig.ctl.stdout)
    log = read_cycles(rig.controller_log())
    c = log.cycles
    assert log.complete and c.size == n["written"] == n["cycles"] and n["dropped"] == 0
    assert n["overruns"] >= 20 and int(c["overruns"][-1]) == n["overruns"]
    assert int(np.sum(np.diff(c["cycle"]) - 1)) == n["overruns"]     # each one counted
    (fault,) = [e for e in log.events if int(e.to_state) == LoopState.FAULT]
    assert fault.cause_code & Fault.OVERRUN_STREAK
    # the hog (or a stall of the shared machine) may trip it first; the freeze at the latest
    within((fault.t_ns - t_stop) * 1e-9, 0.05 + 0.2, "SIGSTOP to overrun fault [s]")
    after = c[c["t_ns"] >= fault.t_ns]
    cur = np.abs(after["current_cmd_A"])
    assert np.all(np.diff(cur) <= 1e-12)
    # the ramp is cycle by cycle (the amplifier ramps over one period per setpoint): while
    # the hog makes the loop skip deadlines it takes more wall time, never more cycles
    assert cur[-1] == 0.0 and np.argmax(cur == 0.0) <= round(0.01 / PERIOD_S) + 2
    print(f"CPU hog {hog_s:.2f} s x{len(hogs)} + 50 ms SIGSTOP at 500 Hz: "
          f"{n['overruns']} overruns in {n['cycles']} cycles")
