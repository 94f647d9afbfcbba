"""Daemon pieces: sd_notify datagrams, the control socket (protocol and permissions), the
realtime settings report, and `rtctl status` against a live socket."""

import json
import os
import socket
import stat

from rtctl.cli import main
from rtctl.config import default_config
from rtctl.host.realtime import apply_realtime_settings, restore_gc
from rtctl.runtime.control_socket import ControlServer, send_command
from rtctl.runtime.sdnotify import SystemdNotifier


def test_sd_notify_sends_ready_watchdog_and_status(tmp_path):
    path = str(tmp_path / "notify")
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(path)
    rx.settimeout(2)
    n = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"})
    assert n.enabled and n.watchdog_interval_ns == 100_000_000
    assert n.ready("ARMED") and n.watchdog() and n.status("RUNNING")
    got = [rx.recv(256).decode() for _ in range(3)]
    assert got == ["READY=1\nSTATUS=ARMED", "WATCHDOG=1", "STATUS=RUNNING"]
    n.close()
    rx.close()
    off = SystemdNotifier({})
    assert not off.enabled and off.ready("x") is False


def test_control_socket_is_owner_only_and_queues_requests(tmp_path, capsys):
    requests = []
    status = {"state": "ARMED", "cycles": 7, "overruns": 1, "dropped_records": 0,
              "lateness_us": {"p50": 1.0, "p99": 5.0, "max": 9.0}, "current_A": 0.0,
              "faults": 0, "last_fault": "", "log": "x.mcap"}
    path = tmp_path / "run" / "c.sock"
    srv = ControlServer(path, lambda: status, requests.append)
    srv.start()
    try:
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
        assert stat.S_IMODE(os.stat(path.parent).st_mode) == 0o700
        assert send_command(path, "status")["status"]["cycles"] == 7
        assert send_command(path, "start")["ok"] and requests == ["start"]
        assert srv.handle('{"cmd": "reboot"}')["ok"] is False
        assert srv.handle("not json")["ok"] is False
        assert main(["status", "--socket", str(path)]) == 0
        out = capsys.readouterr().out
        assert "state ARMED" in out and "cycles 7" in out
        assert main(["clear", "--socket", str(path), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["ok"] and requests[-1] == "clear"
    finally:
        srv.close()
    assert not path.exists()
    assert main(["status", "--socket", str(path)]) == 69


def test_realtime_settings_report_each_setting():
    cfg = default_config().loop
    notes = apply_realtime_settings(cfg)
    try:
        assert notes == ["gc: frozen, disabled in the loop"]
    finally:
        restore_gc(cfg)
    from dataclasses import replace
    notes = apply_realtime_settings(replace(cfg, sched_fifo=True, gc_freeze=False, cpu=0))
    assert any(n.startswith("sched_fifo 50:") for n in notes)
    assert any(n.startswith("cpu affinity 0:") for n in notes)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.sched_setaffinity(0, set(range(os.cpu_count())))
