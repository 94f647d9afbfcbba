"""python-can's `udp_multicast` without the sender's own frames.

A multicast group delivers every datagram to each member on the host, the sender included
(multicast loopback: the other process on this host is reached only that way), and python-can
does not implement `receive_own_messages=False` there. Each end then polled its own frames
too: the controller its SYNC, its command and its heartbeat, each one `select`, `recvmsg`,
msgpack unpacking and a `can.Message` before the decoder rejected its ID — about half of the
frames it read, on the 2 kHz cycle's read path.

`OwnFramesDroppedBus` remembers the datagrams it sent (`OwnDatagrams`: the exact bytes, the
last `OWN_MEMORY`) and drops each one when it comes back, before unpacking, as a CAN
controller does not receive its own frames unless asked. A peer's datagram cannot equal one
of ours: each node sends its own arbitration IDs. One not recognised (forgotten after
`OWN_MEMORY` newer sends) still reaches the reader, which rejects it by ID as before.

`open_python_can_bus(**kwargs)` is `can.Bus(**kwargs)` with this class for `udp_multicast`
(both programs' `open_bus`; the namespace guard, `rtctl.host.netns.bus_options`, runs first).
"""

from __future__ import annotations

import time
from collections import deque

import can
from can import CanProtocol
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from rtctl.host.netns import UDP_MULTICAST

#: Sent datagrams remembered for recognising them when they come back (a few cycles' worth).
OWN_MEMORY = 256


class OwnDatagrams:
    """The datagrams sent and not yet seen back: exact bytes with their multiplicity."""

    __slots__ = ("_count", "_order", "_memory", "dropped")

    def __init__(self, memory: int = OWN_MEMORY) -> None:
        self._count: dict[bytes, int] = {}
        self._order: deque[bytes] = deque()
        self._memory = memory
        self.dropped = 0                 # own datagrams recognised and dropped, ever

    def __len__(self) -> int:
        return sum(self._count.values())

    def sent(self, data: bytes) -> None:
        count, order = self._count, self._order
        if len(order) >= self._memory:
            self._forget(order.popleft())
        order.append(data)
        count[data] = count.get(data, 0) + 1

    def is_own(self, data: bytes) -> bool:
        """True (and forgotten: it comes back once) if `data` is one we sent."""
        if data not in self._count:
            return False
        self._forget(data)
        self.dropped += 1
        return True

    def _forget(self, data: bytes) -> None:
        n = self._count.get(data, 0)
        if n > 1:
            self._count[data] = n - 1
        elif n == 1:
            del self._count[data]


class OwnFramesDroppedBus(UdpMulticastBus):
    """`UdpMulticastBus` that does not receive its own frames (module docstring)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.own = OwnDatagrams()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._can_protocol is not CanProtocol.CAN_FD and msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)
        self.own.sent(data)
        self._multicast.send(data, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        recv, own = self._multicast.recv, self.own
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            result = recv(timeout)
            if not result:
                return None, False
            if not own.is_own(result[0]):
                break
            if deadline is not None:
                timeout = max(0.0, deadline - time.monotonic())
        data, _, timestamp = result
        try:
            msg = unpack_message(data, replace={"timestamp": timestamp}, check=True)
        except Exception as e:
            raise can.CanOperationError("could not unpack received message") from e
        if self._can_protocol is not CanProtocol.CAN_FD and msg.is_fd:
            return None, False
        return msg, False


def open_python_can_bus(**kwargs) -> can.BusABC:
    """`can.Bus(**kwargs)`; for `udp_multicast` an `OwnFramesDroppedBus` (module docstring)."""
    if kwargs.get("interface") != UDP_MULTICAST:
        return can.Bus(**kwargs)
    kwargs = dict(kwargs)
    kwargs.pop("interface")
    kwargs.pop("receive_own_messages", None)
    return OwnFramesDroppedBus(**kwargs)
