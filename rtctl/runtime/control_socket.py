"""Local control of the daemon: a UNIX socket with owner-only permissions.

Protocol: one JSON object per line, e.g. {"cmd": "status"} → one JSON reply line. Commands:
`status`, `start`, `stop`, `clear`, `arm`. The server thread only reads a snapshot function
and queues requests for the loop (handled at its next cycle); it never touches the bus.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import threading
from collections.abc import Callable
from pathlib import Path

COMMANDS = ("status", "start", "stop", "clear", "arm")


class ControlServer:
    """Serves requests on `path` (created 0600, in a folder created 0700 if missing; an
    existing folder must be owned by this user and writable by nobody else)."""

    def __init__(self, path: Path, snapshot: Callable[[], dict],
                 request: Callable[[str], None]) -> None:
        self.path = Path(path)
        self.snapshot = snapshot
        self.request = request
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def start(self) -> None:
        self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        _check_folder(self.path.parent)
        if self.path.exists() or self.path.is_socket():
            self.path.unlink()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, stat.S_IRUSR | stat.S_IWUSR)
        sock.listen(4)
        sock.settimeout(0.2)
        self._sock = sock
        self._thread = threading.Thread(target=self._serve, name="rtctl-control", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except (TimeoutError, OSError):
                continue
            with conn:
                conn.settimeout(1.0)
                try:
                    line = conn.makefile("r").readline()
                    reply = self.handle(line)
                except Exception as e:  # noqa: BLE001 - the server thread must not die
                    reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
                try:
                    conn.sendall((json.dumps(reply) + "\n").encode())
                except OSError:
                    pass

    def handle(self, line: str) -> dict:
        try:
            msg = json.loads(line)
        except json.JSONDecodeError:
            return {"ok": False, "error": "expected one JSON object per line"}
        cmd = msg.get("cmd") if isinstance(msg, dict) else None
        if cmd not in COMMANDS:
            return {"ok": False, "error": f"unknown command {cmd!r}; use {', '.join(COMMANDS)}"}
        if cmd != "status":
            self.request(cmd)
        return {"ok": True, "status": self.snapshot()}

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        if self._sock is not None:
            self._sock.close()
        if self.path.is_socket():
            self.path.unlink()


def _check_folder(folder: Path) -> None:
    """The socket's folder must be ours and writable by nobody else: whoever can write it
    can replace the socket with their own (raises PermissionError naming the problem)."""
    st = os.stat(folder)
    if st.st_uid != os.getuid():
        raise PermissionError(f"control socket folder {folder} is owned by uid {st.st_uid}, "
                              f"not by this user ({os.getuid()})")
    if st.st_mode & 0o022:
        raise PermissionError(f"control socket folder {folder} has mode "
                              f"{stat.S_IMODE(st.st_mode):o}: group or others can write it; "
                              f"use a private folder (mode 700)")


def send_command(path: Path, cmd: str, timeout_s: float = 2.0) -> dict:
    """Client side: send one command, return the reply (raises OSError if no daemon)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        s.sendall((json.dumps({"cmd": cmd}) + "\n").encode())
        data = s.makefile("r").readline()
    return json.loads(data)


def default_socket_path() -> Path:
    """$XDG_RUNTIME_DIR/rtctl/control.sock, else /tmp/rtctl-$UID/control.sock."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    root = Path(base) / "rtctl" if base else Path(f"/tmp/rtctl-{os.getuid()}")
    return root / "control.sock"
