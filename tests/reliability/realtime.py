"""Cross-process rig for the kill and resource tests: `plant-sim serve` and `rtctl run`, each
its own process, on a python-can-remote server bound to 127.0.0.1 (nothing leaves loopback).

Both processes' output is read by threads into line lists, so a test can wait for a line with
a timeout without blocking on a pipe. Times: the loop and the emulator both run on
CLOCK_MONOTONIC, so `time.monotonic_ns()` in the test is on the logs' clock.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

from rtctl.recording.record import LoopState
from rtctl.runtime.control_socket import send_command
from rtctl.runtime.safety import Fault
from rtctl.sim import remote_server
from tests.timing import TimingMiss, within

#: 500 Hz with a light truth plant (the design-model truth at 32² points: ~1/3 of the
#: independent truth's CPU a period): the rig keeps its deadlines on a shared 2-core VM.
#: Tracking over the websocket transport is poor (two free-running processes, ~1 ms of
#: transport and phase delay), so the envelope and innovation checks are opened here: these
#: tests are about signals, kills and logs, and must not fault on tracking by chance.
SETS = ("loop.rate_hz=500", "plant_sim.truth=design-model", "plant_sim.hysteresis_points=32",
        "reference.duration_s=1.5",
        "reference.ramp_s=0.2", "reference.rpm=600", "loop.busy_wait_us=300",
        "safety.heartbeat_timeout_s=0.1", "safety.sensor_timeout_cycles=50",
        "plant_sim.watchdog_s=0.05", "safety.innovation_limit_m=1e-3", "design.delay_s=0.002",
        "safety.envelope_min_m=-1e-3", "safety.envelope_max_m=1e-3", "log.flush_s=0.05",
        # nor on the latency estimate (a ~1 ms undesigned transport and phase delay)
        "safety.latency_fault_margin_s=1.0", "safety.latency_error_limit_m=1.0")
PERIOD_S = 1 / 500


def start_remote_server() -> tuple[subprocess.Popen, str]:
    """A python-can-remote server on 127.0.0.1, on a private virtual channel, at the port its
    own listening socket holds (reported by the server: no free-port race)."""
    return remote_server.start_remote_server(f"rel-{uuid.uuid4().hex[:12]}")


def stop_process(proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


class Proc:
    """A child process whose stdout and stderr are collected line by line by threads."""

    def __init__(self, argv: list[str], **popen) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.p = subprocess.Popen([str(a) for a in argv], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=env, **popen)
        self.out: list[str] = []
        self.err: list[str] = []
        self._cv = threading.Condition()
        self._threads = [threading.Thread(target=self._pump, args=(s, dst), daemon=True)
                         for s, dst in ((self.p.stdout, self.out), (self.p.stderr, self.err))]
        for t in self._threads:
            t.start()

    def _pump(self, stream, dst: list[str]) -> None:
        for line in stream:
            with self._cv:
                dst.append(line)
                self._cv.notify_all()

    @property
    def pid(self) -> int:
        return self.p.pid

    def wait_for(self, pattern: str, timeout_s: float, stream: str = "out") -> str:
        """The first line matching `pattern` (waits for it); AssertionError on timeout."""
        lines = self.out if stream == "out" else self.err
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                for line in lines:
                    if rx.search(line):
                        return line
                left = deadline - time.monotonic()
                if left <= 0 or (self.p.poll() is not None and not self._alive_threads()):
                    raise AssertionError(f"{pattern!r} not seen in {timeout_s} s; stdout: "
                                         f"{''.join(self.out)}\nstderr: {''.join(self.err)}")
                self._cv.wait(min(left, 0.05))

    def _alive_threads(self) -> bool:
        return any(t.is_alive() for t in self._threads)

    def finish(self, timeout_s: float = 30.0) -> int:
        """Wait for the exit; returns the exit code (output collected)."""
        rc = self.p.wait(timeout_s)
        for t in self._threads:
            t.join(5.0)
        return rc

    @property
    def stdout(self) -> str:
        return "".join(self.out)

    @property
    def stderr(self) -> str:
        return "".join(self.err)


class Rig:
    """Emulator and daemon on one remote bus; logs under `root`."""

    def __init__(self, root: Path, remote: str, schedule: Path, *, autostart: bool = True,
                 sets: tuple[str, ...] = (), log_dir: Path | None = None,
                 new_session: bool = False, emulator_sets: tuple[str, ...] = ()) -> None:
        self.root = root
        self.remote = remote
        self.schedule = schedule
        self.emu_dir = root / "emu"
        self.log_dir = log_dir or root / "ctl"
        self._sock_dir = Path(tempfile.mkdtemp(prefix="rel-"))      # short path for AF_UNIX
        self.socket = self._sock_dir / "ctl.sock"
        self.sets = (*SETS, *sets)
        self.emu = Proc([sys.executable, "-m", "plant_sim.cli", "serve", "--interface",
                         "remote", "--channel", remote, "--log", self.emu_dir, "--json",
                         *_flags((*self.sets, *emulator_sets))])
        self.emu.wait_for("serving on", 30, stream="err")
        self.ctl = Proc([sys.executable, "-m", "rtctl.cli", "run", "--schedule", schedule,
                         "--interface", "remote", "--channel", remote, "--log", self.log_dir,
                         "--socket", self.socket, *(["--autostart"] if autostart else []),
                         *_flags(self.sets)], start_new_session=new_session)

    # ---------------------------------------------------------------- processes
    def recorder_pid(self, timeout_s: float = 10.0) -> int:
        """The daemon's recorder child (multiprocessing spawn, not the resource tracker)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for pid in children(self.ctl.pid):
                cmd = cmdline(pid)
                if "spawn_main" in cmd and "resource_tracker" not in cmd:
                    return pid
            time.sleep(0.05)
        raise AssertionError("no recorder process found")

    def signal(self, sig: int) -> int:
        """Send `sig` to the daemon; returns the monotonic time just before [ns]."""
        t = time.monotonic_ns()
        os.kill(self.ctl.pid, sig)
        return t

    def close(self) -> None:
        """Stop whatever still runs (daemon first, its whole session if it has one)."""
        for proc in (self.ctl, self.emu):
            if proc.p.poll() is None:
                proc.p.send_signal(signal.SIGTERM)
                try:
                    proc.finish(30)
                except subprocess.TimeoutExpired:
                    proc.p.kill()
                    proc.finish(10)
        for p in self._sock_dir.glob("*"):
            p.unlink()
        self._sock_dir.rmdir()

    # ---------------------------------------------------------------- outputs
    def controller_log(self) -> Path:
        (log,) = sorted(self.log_dir.glob("*.mcap"))
        return log

    def truth_log(self) -> Path:
        (log,) = sorted(self.emu_dir.glob("*.mcap"))
        return log


def children(pid: int) -> list[int]:
    """Child process ids (Linux /proc)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _flags(sets) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


def final_counts(stdout: str) -> dict[str, int]:
    """Counts of the daemon's last line ('N cycles, M overruns, W records written, D dropped')."""
    from rtctl.runtime.daemon import final_counts as parse

    counts = parse(stdout)
    assert counts is not None, stdout
    return counts


# ---------------------------------------------------------------- outcomes
#: Faults a shared machine provokes by scheduling alone (late or missing frames, a late
#: cycle, a stale sample against the prediction). Any other fault is a failure of the code.
JITTER_FAULTS = (Fault.SENSOR_TIMEOUT | Fault.AMP_HEARTBEAT | Fault.AMP_FAULT
                 | Fault.INNOVATION | Fault.OVERRUN_STREAK
                 | Fault.LATENCY    # the loop's timing really is off the design's on a loaded VM
                 | Fault.AMP_TRACKING)   # an emulator starved of the CPU reports its current late
#: A signal is handled at the next cycle; this much wall time allows for a stalled VM.
SIGNAL_HANDLED_S = 0.25


def assert_jitter_fault(event) -> None:
    """A FAULT transition whose cause the machine's timing explains; AssertionError (not
    retried) for any other cause: envelope, non-finite, recorder lost."""
    other = int(event.cause_code) & ~int(JITTER_FAULTS)
    assert int(event.cause_code) and not other, \
        f"fault not explained by timing: {event.cause!r} (bits {Fault(other)!r})"


def stop_outcome(events, t_signal_ns: int, from_state: int, cycles=None) -> str:
    """What a session did with a SIGTERM sent at `t_signal_ns`: 'stopped' (a stop request
    from `from_state`, handled within SIGNAL_HANDLED_S, no fault before it) or 'faulted' (a
    fault the machine's timing explains, before the stop was handled). Each outcome has its
    own asserts; a late stop is a TimingMiss, everything else an AssertionError.

    An event is stamped with its cycle's deadline, not the wall time the cycle ran: a cycle
    that woke 6 ms late (a stalled VM) handles a signal sent after its deadline. With the
    `cycles` records the stop's cycle must have ended (deadline + lateness + compute) after
    the signal; without them, its deadline must follow the signal."""
    stops = [e for e in events if e.cause == "stop requested"]
    faults = [e for e in events if int(e.to_state) == LoopState.FAULT]
    assert stops or faults, f"neither a stop nor a fault: {[e.cause for e in events]}"
    if faults and (not stops or faults[0].t_ns < stops[0].t_ns):
        fault = faults[0]
        assert_jitter_fault(fault)
        within((fault.t_ns - t_signal_ns) * 1e-9, SIGNAL_HANDLED_S,
               "SIGTERM not handled before a later fault [s]")
        return "faulted"
    stop = stops[0]
    assert int(stop.from_state) == from_state, (stop, from_state)
    ran_until_ns = stop.t_ns
    if cycles is not None:
        (row,) = cycles[cycles["cycle"] == stop.cycle]
        ran_until_ns += int(row["lateness_ns"]) + int(row["compute_ns"])
    assert ran_until_ns >= t_signal_ns, "a stop handled before the signal was sent"
    within((stop.t_ns - t_signal_ns) * 1e-9, SIGNAL_HANDLED_S, "SIGTERM to stop [s]")
    return "stopped"


def require_state(sock: Path, state: str) -> dict:
    """The daemon's status, which must be `state` before a test acts on it: a fault that the
    machine's timing explains is a TimingMiss (the case was not exercised), any other state
    an AssertionError."""
    s = send_command(sock, "status")["status"]
    if s["state"] == "FAULT" and s["faults"] and not s["faults"] & ~int(JITTER_FAULTS):
        raise TimingMiss(f"faulted under jitter before the test acted: {s['last_fault']}")
    assert s["state"] == state, s
    return s


def fault_line(line: str) -> None:
    """A daemon transition line into FAULT where none was expected ('RUNNING -> FAULT:
    sensor_timeout|innovation'): a TimingMiss when every cause named is a timing fault, else
    an AssertionError naming the line."""
    names = {f.name.lower() for f in Fault if f & JITTER_FAULTS}
    causes = set(line.split(":", 1)[1].strip().split("|")) if ":" in line else set()
    assert causes and causes <= names, f"fault not explained by timing: {line.strip()}"
    raise TimingMiss(f"faulted under jitter: {line.strip()}")
