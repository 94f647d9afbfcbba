"""A non-blocking poll and a frame sender of a python-can bus for the per-cycle hot paths.

`BusABC.recv(0.0)` wraps the interface's `_recv_internal(timeout)` in a generic loop: it
reads the clock twice, applies the software filters and logs every frame (~1 µs a call
here, three calls a cycle). With no software filters installed, a poll with timeout 0 is
exactly `_recv_internal(0.0)[0]`, so `nonblocking_poll` returns that when the bus uses the
base class's `recv`, and falls back to `recv(0.0)` for any bus that overrides it or has
filters. The bus's filters must not change after the poll is made (ours never do). A bus
with a `poll_nowait()` of its own (`rtctl.host.multicast_bus`: one non-blocking `recvmsg`,
no `select`) and no filters is polled with that.

`frame_sender(bus, encoder)` sends one kind of frame by its payload: the bus's own
`raw_sender(arbitration_id, is_fd)` where it has one (the multicast bus: the datagram from a
template, no `can.Message`, no msgpack map built a frame), else `bus.send(encoder.message(data),
timeout)`. Either raises `can.CanError` when the bus refuses the frame.
"""

from __future__ import annotations

from collections.abc import Callable

import can


def nonblocking_poll(bus: can.BusABC) -> Callable[[], can.Message | None]:
    """A function returning the next received frame, or None when none is waiting."""
    filtered = bool(getattr(bus, "_filters", None))
    own = getattr(bus, "poll_nowait", None)
    if own is not None and not filtered:
        return own
    if type(bus).recv is can.BusABC.recv and not filtered:
        recv_internal = bus._recv_internal

        def poll() -> can.Message | None:
            return recv_internal(0.0)[0]
    else:
        recv = bus.recv

        def poll() -> can.Message | None:
            return recv(0.0)
    return poll


def frame_sender(bus: can.BusABC, encoder, timeout: float | None = 0.0
                 ) -> Callable[[bytes], None]:
    """`send(data)`: one frame of `encoder`'s kind (a `rtctl.protocol.FrameEncoder`) carrying
    `data` (module docstring); `timeout` as python-can's `send` takes it (0: never block)."""
    raw = getattr(bus, "raw_sender", None)
    if raw is not None:
        return raw(encoder.arbitration_id, encoder.is_fd, timeout)
    message = encoder.message

    def sender(data: bytes) -> None:
        bus.send(message(data), timeout)      # looked up each time: a wrapper may replace it
    return sender
