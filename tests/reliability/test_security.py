"""Security: local control only over an owner-only UNIX socket, nothing listening beyond
loopback, viewers bound to 127.0.0.1, no usage analytics leaving the machine."""

from __future__ import annotations

import json
import os
import re
import signal
import stat
import time
from pathlib import Path

import pytest

from rtctl.recording.live import DEFAULT_CONNECT_URL, LiveView, RerunSpec
from rtctl.runtime.control_socket import ControlServer, default_socket_path, send_command
from tests.reliability.realtime import Rig, children

ROOT = Path(__file__).resolve().parents[2]
LISTEN = "0A"                         # TCP state LISTEN in /proc/net/tcp*


def _server(path: Path) -> ControlServer:
    s = ControlServer(path, lambda: {"state": "IDLE"}, lambda cmd: None)
    s.start()
    return s


def test_default_control_socket_is_owner_only(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "run"))
    (tmp_path / "run").mkdir(mode=0o755)
    path = default_socket_path()
    s = _server(path)
    try:
        assert stat.S_ISSOCK(path.stat().st_mode)
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
        assert path.parent.stat().st_uid == os.getuid()
        assert send_command(path, "status")["status"] == {"state": "IDLE"}
    finally:
        s.close()
    assert not path.exists()


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o1777])
def test_control_socket_refuses_a_folder_others_can_write(tmp_path, mode):
    folder = tmp_path / "shared"
    folder.mkdir()
    folder.chmod(mode)
    with pytest.raises(OSError, match="group or others can write"):
        _server(folder / "ctl.sock")
    assert not (folder / "ctl.sock").exists()


def test_control_socket_refuses_a_folder_of_another_user(tmp_path, monkeypatch):
    folder = tmp_path / "theirs"
    folder.mkdir(mode=0o700)
    monkeypatch.setattr(os, "getuid", lambda: os.stat(folder).st_uid + 1)
    with pytest.raises(OSError, match="owned by uid"):
        _server(folder / "ctl.sock")


def _socket_inodes(pid: int) -> set[int]:
    out = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            m = re.fullmatch(r"socket:\[(\d+)\]", os.readlink(fd))
        except OSError:
            continue
        if m:
            out.add(int(m.group(1)))
    return out


def _inet_sockets() -> list[tuple[str, str, str, int]]:
    """(table, local address hex, state, inode) of every inet socket of the machine."""
    rows = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        p = Path(f"/proc/net/{table}")
        if not p.exists():
            continue
        for line in p.read_text().splitlines()[1:]:
            f = line.split()
            rows.append((table, f[1], f[3], int(f[9])))
    return rows


def _is_loopback(table: str, local: str) -> bool:
    addr = local.split(":")[0]
    if table.endswith("6"):
        return addr in ("00000000000000000000000001000000",                # ::1
                        "0000000000000000FFFF00000100007F")                # ::ffff:127.0.0.1
    return addr.endswith("7F")                                             # 127.x.x.x


def test_running_daemon_listens_on_nothing_but_its_unix_socket(tmp_path, remote, rt_schedule):
    rig = Rig(tmp_path, remote, rt_schedule, autostart=False)
    try:
        rig.ctl.wait_for(r"IDLE -> ARMED", 60)
        sock = rig.socket
        assert stat.S_IMODE(sock.stat().st_mode) == 0o600
        assert stat.S_IMODE(sock.parent.stat().st_mode) == 0o700
        daemon = {rig.ctl.pid, *children(rig.ctl.pid)}               # loop + recorder
        assert len(daemon) >= 2
        rows = _inet_sockets()
        for who, pids in (("daemon", daemon), ("emulator", {rig.emu.pid})):
            inodes = set().union(*(_socket_inodes(p) for p in pids))
            mine = [r for r in rows if r[3] in inodes]
            listening = [r for r in mine if r[0].startswith("tcp") and r[2] == LISTEN]
            assert listening == [], (who, listening)
            assert all(_is_loopback(t, a) for t, a, _, _ in mine if t.startswith("udp")), mine
            # its only inet traffic is the connection to the bus server on 127.0.0.1
            assert all(_is_loopback(t, a) for t, a, _, _ in mine), (who, mine)
        port = int(remote.rsplit(":", 1)[1].strip("/"))
        server = [r for r in rows if r[2] == LISTEN and int(r[1].split(":")[1], 16) == port]
        assert server and all(_is_loopback(t, a) for t, a, _, _ in server), server
        assert json.loads(json.dumps(send_command(sock, "status")))["ok"]
    finally:
        rig.ctl.p.send_signal(signal.SIGTERM)
        rig.ctl.finish(30)
        rig.close()
    assert rig.ctl.p.returncode == 0, rig.ctl.stderr


def test_rerun_connect_default_is_loopback():
    assert re.match(r"rerun\+http://127\.0\.0\.1:\d+/", DEFAULT_CONNECT_URL)


def test_spawned_viewer_binds_loopback_and_has_analytics_off(tmp_path, monkeypatch):
    import rerun_bindings

    seen = {}

    def fake_spawn(**kwargs):
        seen.update(kwargs, env=dict(os.environ))
        return None

    monkeypatch.setattr(rerun_bindings, "spawn", fake_spawn)
    monkeypatch.setattr(rerun_bindings, "connect_grpc", lambda *a, **k: None)
    monkeypatch.setenv("XDG_CONFIG_HOME", os.environ.get("XDG_CONFIG_HOME", ""))
    LiveView(RerunSpec("spawn"), 10, config_home=tmp_path / "cfg")
    cfg = Path(seen["env"]["XDG_CONFIG_HOME"]) / "rerun" / "analytics.json"
    assert json.loads(cfg.read_text())["analytics_enabled"] is False
    args = list(seen.get("extra_args") or [])
    assert "--bind" in args and args[args.index("--bind") + 1] in ("127.0.0.1", "::1"), seen


def test_no_code_talks_beyond_loopback():
    """No URL to another host, no HTTP client, no wildcard bind in the shipped code."""
    url = re.compile(r"\b(?:https?|wss?|rerun\+https?)://([^/:\s\"'`{}]+)")
    bad = []
    for folder in ("rtctl", "plant_sim", "tools"):
        for path in (ROOT / folder).rglob("*.py"):
            text = path.read_text()
            bad += [f"{path}: {h}" for h in url.findall(text)
                    if h not in ("127.0.0.1", "localhost", "[::1]")]
            bad += [f"{path}: {m}" for m in re.findall(
                r"^\s*(?:import|from) (requests|urllib\.request|http\.client|httpx|aiohttp)\b",
                text, re.M)]
            bad += [f"{path}: wildcard bind" for _ in re.findall(r"['\"]0\.0\.0\.0['\"]", text)]
    assert bad == []


def test_control_socket_answers_from_the_moment_it_exists(tmp_path, remote, rt_schedule):
    """A status request while the daemon is still starting (socket up, recorder starting)
    gets an answer, and the socket keeps answering afterwards."""
    rig = Rig(tmp_path, remote, rt_schedule, autostart=False)
    try:
        deadline = time.monotonic() + 60
        while not rig.socket.exists():
            assert time.monotonic() < deadline and rig.ctl.p.poll() is None, rig.ctl.stderr
            time.sleep(0.002)
        early = None
        while early is None:                  # bind() makes the file just before listen()
            try:
                early = send_command(rig.socket, "status")
            except ConnectionRefusedError:
                assert time.monotonic() < deadline
                time.sleep(0.001)
        assert early["ok"] and early["status"]["state"] in ("IDLE", "ARMED"), early
        rig.ctl.wait_for(r"IDLE -> ARMED", 60)
        late = send_command(rig.socket, "status")
        assert late["ok"] and late["status"]["state"] == "ARMED", late
    finally:
        rig.ctl.p.send_signal(signal.SIGTERM)
        rig.ctl.finish(30)
        rig.close()
    assert rig.ctl.p.returncode == 0, rig.ctl.stderr
