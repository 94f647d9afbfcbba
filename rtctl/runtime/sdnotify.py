"""systemd `Type=notify` protocol (sd_notify) without a dependency: a datagram to
$NOTIFY_SOCKET. Does nothing when not started by systemd."""

from __future__ import annotations

import os
import socket


class SystemdNotifier:
    """READY=1 once ARMED, WATCHDOG=1 from inside the loop, STATUS=... lines."""

    def __init__(self, environ: dict | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self.enabled = bool(addr)
        self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
        self._sock = None
        usec = env.get("WATCHDOG_USEC", "")
        self.watchdog_interval_ns = int(usec) * 1000 // 2 if usec.isdigit() else 0
        if self.enabled:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)

    def notify(self, text: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto(text.encode(), self._addr)
            return True
        except OSError:
            return False

    def ready(self, status: str) -> bool:
        return self.notify(f"READY=1\nSTATUS={status}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, status: str) -> bool:
        return self.notify(f"STATUS={status}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
