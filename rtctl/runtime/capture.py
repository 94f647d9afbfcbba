"""CAN traffic capture (candump `-L` log format) and playback onto a bus.

`CapturingBus` wraps the loop's bus: every frame received or sent is appended to a
python-can `.log` file (the candump-compatible format, ~1 µs a frame, buffered), so a run's
traffic can be inspected with can-utils or replayed with `rtctl can play`. Capture is off
unless asked for (`rtctl run --capture FILE`).
"""

from __future__ import annotations

import time
from pathlib import Path

import can


class CapturingBus(can.BusABC):
    """A transparent proxy over another bus that logs rx and tx frames."""

    def __init__(self, inner: can.BusABC, path: str | Path) -> None:
        self.inner = inner
        self.path = Path(path)
        self.writer = can.Logger(str(self.path))
        self.channel_info = f"{inner.channel_info} (captured to {self.path})"
        self.frames = 0
        super().__init__(channel=getattr(inner, "channel", "capture"))

    def _recv_internal(self, timeout):
        msg = self.inner.recv(timeout)
        if msg is not None:
            self.writer.on_message_received(msg)
            self.frames += 1
        return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        if not msg.timestamp:
            # candump logs carry wall-clock (epoch) stamps; loop timing never uses this
            msg.timestamp = time.clock_gettime(time.CLOCK_REALTIME)
        self.writer.on_message_received(msg)
        self.frames += 1

    def shutdown(self) -> None:
        self.writer.stop()
        self.inner.shutdown()
        super().shutdown()


def play_capture(path: str | Path, bus: can.BusABC, *, realtime: bool = True,
                 skip_s: float = 60.0) -> int:
    """Send every frame of a capture onto `bus` (timed like the original if realtime)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such capture file")
    reader = can.LogReader(str(path))
    frames = can.MessageSync(reader, timestamps=True, skip=skip_s) if realtime else reader
    n = 0
    for msg in frames:
        bus.send(msg)
        n += 1
    return n
