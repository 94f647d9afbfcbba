"""The systemd watchdog: WATCHDOG=1 at half of WATCHDOG_USEC, from the daemon's housekeeping
thread (never from the loop's cycle), only while the loop makes progress, on a non-blocking
socket. A fake NOTIFY_SOCKET (a unix datagram socket bound here) plays systemd."""

from __future__ import annotations

import os
import socket
import threading
import time

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import save_schedule
from rtctl.runtime.housekeeping import Housekeeping
from rtctl.runtime.sdnotify import SystemdNotifier, watchdog_interval_ns
from tests.logtools.helpers import run_cli
from tests.reliability.busprobe import LENIENT, SETS, live_bus
from tests.timing import within

WATCHDOG_USEC = 100_000                 # systemd's deadline: 100 ms; pings due every 50 ms
HALF_S = WATCHDOG_USEC * 1e-6 / 2


class FakeSystemd:
    """A bound AF_UNIX datagram socket; `datagrams()` drains it with arrival times [s]."""

    def __init__(self, path) -> None:
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.got: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        self.sock.settimeout(0.02)
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self.got.append((time.monotonic(), data.decode()))

    def close(self) -> list[tuple[float, str]]:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()
        return self.got

    def env(self) -> dict:
        return {"NOTIFY_SOCKET": self.path, "WATCHDOG_USEC": str(WATCHDOG_USEC)}


def _ping_times(got) -> np.ndarray:
    return np.array([t for t, text in got if text == "WATCHDOG=1"])


def test_watchdog_interval_is_half_and_only_for_this_process():
    pid = str(os.getpid())
    assert watchdog_interval_ns({"WATCHDOG_USEC": "200000"}) == 100_000_000
    assert watchdog_interval_ns({"WATCHDOG_USEC": "200000", "WATCHDOG_PID": pid}) == 1e8
    assert watchdog_interval_ns({"WATCHDOG_USEC": "200000", "WATCHDOG_PID": "1"}) == 0
    assert watchdog_interval_ns({"WATCHDOG_USEC": "x"}) == 0
    assert watchdog_interval_ns({}) == 0


def test_a_full_notify_queue_never_blocks_the_sender(tmp_path):
    """systemd not reading (hung, or busy): the sends fail fast instead of stalling."""
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(str(tmp_path / "notify"))
    n = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "notify")})
    results: list[bool] = []
    sender = threading.Thread(target=lambda: results.extend(n.watchdog() for _ in range(5000)),
                              daemon=True)
    sender.start()
    sender.join(10.0)
    try:
        assert not sender.is_alive(), "sendto blocked on a full queue"
        assert any(results) and not all(results)      # the queue filled up; no stall
    finally:
        n.close()
        rx.close()


@pytest.mark.realtime
def test_housekeeping_pings_at_half_the_interval_while_the_loop_progresses(tmp_path):
    fake = FakeSystemd(tmp_path / "notify")
    cycles = {"n": 0}
    keeper = Housekeeping(SystemdNotifier(fake.env()), lambda: cycles["n"], lambda: "RUNNING",
                          lambda: "", lambda line: None)
    keeper.start()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.6:                 # a loop cycling at ~1 kHz
        cycles["n"] += 1
        time.sleep(0.001)
    t_hang = time.monotonic()
    time.sleep(0.3)                                    # the loop hangs: no more progress
    keeper.stop()
    pings = _ping_times(fake.close())
    before, after = pings[pings <= t_hang], pings[pings > t_hang + HALF_S]
    # ~0.6 s / 50 ms = 12 pings; the first at once
    assert 8 <= before.size <= 14, before - t0
    assert after.size == 0, "pinged while the loop made no progress"
    gaps = np.diff(before)
    within(abs(float(np.median(gaps)) - HALF_S), 0.2 * HALF_S, "median ping gap off half [s]")
    within(float(gaps.max()), 2 * HALF_S, "longest ping gap (systemd's deadline) [s]")


@pytest.fixture(scope="module")
def schedule(tmp_path_factory):
    path = tmp_path_factory.mktemp("wd") / "wd.schedule"
    save_schedule(design_schedule(load_config(sets=SETS)), path)
    return path


@pytest.mark.realtime
def test_the_daemon_pings_from_housekeeping_not_from_the_loop(capsys, tmp_path, schedule,
                                                              monkeypatch):
    fake = FakeSystemd(tmp_path / "notify")
    for key, value in fake.env().items():
        monkeypatch.setenv(key, value)
    callers: list[int] = []
    real = SystemdNotifier.watchdog

    def watchdog(self):
        callers.append(threading.get_ident())
        return real(self)

    monkeypatch.setattr(SystemdNotifier, "watchdog", watchdog)
    run_s = 0.8
    with live_bus("wd") as (channel, _listener):
        argv = ["run", "--schedule", schedule, "--interface", "virtual", "--channel", channel,
                "--log", tmp_path / "logs", "--socket", tmp_path / "ctl.sock", "--autostart",
                "--max-seconds", str(run_s), *[a for x in (*SETS, *LENIENT) for a in ("--set", x)]]
        rc, out, err = run_cli(argv, capsys)
    got = fake.close()
    assert rc == 0, err
    texts = [text for _, text in got]
    assert any(t.startswith("READY=1") for t in texts) and "STOPPING=1" in texts, texts
    # the loop runs in this (the main) thread: not one ping from it
    assert callers and threading.main_thread().ident not in callers
    pings = _ping_times(got)
    expected = run_s / HALF_S                          # ~16 over the run (at 100 Hz: 80)
    assert 0.5 * expected <= pings.size <= 1.5 * expected + 2, pings.size
    gaps = np.diff(pings)
    within(float(gaps.max()), 2 * HALF_S, f"longest ping gap (systemd's deadline) [s] at "
           f"{int(np.argmax(gaps))} of {gaps.size}")
