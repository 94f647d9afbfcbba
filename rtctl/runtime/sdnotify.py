"""systemd `Type=notify` protocol (sd_notify) without a dependency: a datagram to
$NOTIFY_SOCKET. Does nothing when not started by systemd.

The watchdog: systemd sets WATCHDOG_USEC (and WATCHDOG_PID) when the unit has WatchdogSec=;
the service must send WATCHDOG=1 at least once per WATCHDOG_USEC, and sd_watchdog_enabled(3)
advises half of it. `watchdog_interval_ns` is that half (0: no watchdog for this process).
The socket is non-blocking: a full queue at systemd's end loses one datagram, it never stalls
the sender.
"""

from __future__ import annotations

import os
import socket


def watchdog_interval_ns(env) -> int:
    """Half of WATCHDOG_USEC [ns], or 0 when unset, malformed, zero, or meant for another
    process (WATCHDOG_PID set to a pid that is not ours)."""
    usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
    if not usec.isdigit() or (pid and (not pid.isdigit() or int(pid) != os.getpid())):
        return 0
    return int(usec) * 1000 // 2


class SystemdNotifier:
    """READY=1 once ARMED, WATCHDOG=1 from the daemon's housekeeping thread (see
    rtctl.runtime.housekeeping), STATUS=... lines."""

    def __init__(self, environ: dict | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self.enabled = bool(addr)
        self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
        self._sock = None
        self.watchdog_interval_ns = watchdog_interval_ns(env) if self.enabled else 0
        if self.enabled:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)

    def notify(self, text: str) -> bool:
        """Send one datagram; False when disabled, or when it could not be sent now."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto(text.encode(), self._addr)
            return True
        except OSError:                 # BlockingIOError (queue full) included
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
