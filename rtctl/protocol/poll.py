"""A non-blocking poll of a python-can bus for the per-cycle hot paths.

`BusABC.recv(0.0)` wraps the interface's `_recv_internal(timeout)` in a generic loop: it
reads the clock twice, applies the software filters and logs every frame (~1 µs a call
here, three calls a cycle). With no software filters installed, a poll with timeout 0 is
exactly `_recv_internal(0.0)[0]`, so `nonblocking_poll` returns that when the bus uses the
base class's `recv`, and falls back to `recv(0.0)` for any bus that overrides it or has
filters. The bus's filters must not change after the poll is made (ours never do).
"""

from __future__ import annotations

from collections.abc import Callable

import can


def nonblocking_poll(bus: can.BusABC) -> Callable[[], can.Message | None]:
    """A function returning the next received frame, or None when none is waiting."""
    if type(bus).recv is can.BusABC.recv and not getattr(bus, "_filters", None):
        recv_internal = bus._recv_internal

        def poll() -> can.Message | None:
            return recv_internal(0.0)[0]
    else:
        recv = bus.recv

        def poll() -> can.Message | None:
            return recv(0.0)
    return poll
