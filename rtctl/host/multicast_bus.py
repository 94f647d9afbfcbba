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

Its hot paths (`rtctl.protocol.nonblocking_poll` and `frame_sender` use them) cost what the
2 kHz cycle can spend on them: `poll_nowait` is one non-blocking `recvmsg` (python-can's
`recv(0)` is a `select` and then a `recvmsg`: two system calls a frame and one more for the
empty poll that ends every read), and `raw_sender` sends a frame's datagram from a template,
the bytes python-can's `pack_message` makes of the same `can.Message` (timestamp 0, as the
frame encoders send; the receiver stamps the arrival) with the payload put in, without a
`can.Message` or a msgpack map built per frame. Sending a 2 kHz cycle's SYNC and command
the python-can way cost ~15 µs a frame hot, ~40-55 µs in a realtime session here.

`open_python_can_bus(**kwargs)` is `can.Bus(**kwargs)` with this class for `udp_multicast`
(both programs' `open_bus`; the namespace guard, `rtctl.host.netns.bus_options`, runs first).
"""

from __future__ import annotations

import socket
import struct
import time
from collections import deque
from collections.abc import Callable

import can
from can import CanProtocol
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.bus import SO_TIMESTAMPNS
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

    def raw_sender(self, arbitration_id: int, is_fd: bool, timeout: float | None = 0.0
                   ) -> Callable[[bytes], None]:
        """`send(data)`: the frame (11-bit `arbitration_id`, FD with bit-rate switching when
        `is_fd`) carrying `data`, as `send(encoder.message(data), timeout)` sends it, byte for
        byte (module docstring). With timeout 0 it never blocks: a full socket buffer is
        `can.CanTimeoutError`, any other socket error `can.CanOperationError`; any other
        timeout is python-can's (the datagram handed to its socket sender)."""
        if self._can_protocol is not CanProtocol.CAN_FD and is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        mc = self._multicast
        sock, dest, own_sent = mc._socket, mc._send_destination, self.own.sent
        blocking = timeout != 0.0
        templates: dict[int, tuple[bytes, bytes]] = {}

        def send(data: bytes) -> None:
            t = templates.get(len(data))
            if t is None:
                t = templates[len(data)] = datagram_template(arbitration_id, is_fd, len(data))
            datagram = t[0] + data + t[1]
            own_sent(datagram)
            if blocking:
                mc.send(datagram, timeout)
                return
            try:
                sent = sock.sendto(datagram, socket.MSG_DONTWAIT, dest)
            except BlockingIOError:
                raise can.CanTimeoutError() from None
            except OSError as error:
                raise can.CanOperationError("failed to send via socket") from error
            if sent < len(datagram):
                raise can.CanTimeoutError()
        return send

    def poll_nowait(self) -> can.Message | None:
        """The next frame of a peer waiting in the socket, or None: what `recv(0.0)` returns,
        in one non-blocking `recvmsg` a datagram (no software filters: `nonblocking_poll`
        uses it only without them). Own datagrams and, on a classic bus, FD frames are
        dropped and read past (python-can's `recv` returned None at an FD frame there)."""
        mc = self._multicast
        if not mc.timestamp_nanosecond:              # no SO_TIMESTAMPNS: python-can's way
            return self._recv_internal(0.0)[0]
        recvmsg, own, fd = mc._socket.recvmsg, self.own, self._can_protocol is CanProtocol.CAN_FD
        size, anc_size, fmt = mc.max_buffer, mc.received_ancillary_buffer_size, \
            mc.received_timestamp_struct
        while True:
            try:
                data, ancillary, _, _ = recvmsg(size, anc_size, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return None
            except OSError as error:
                raise can.CanOperationError("failed to receive via socket") from error
            if own.is_own(data):
                continue
            if len(ancillary) != 1 or ancillary[0][:2] != (socket.SOL_SOCKET, SO_TIMESTAMPNS):
                raise can.CanOperationError("received control message type that was not "
                                            "requested")
            seconds, nanoseconds = struct.unpack(fmt, ancillary[0][2])
            try:
                msg = unpack_message(data, replace={"timestamp": seconds + nanoseconds * 1e-9},
                                     check=True)
            except Exception as e:
                raise can.CanOperationError("could not unpack received message") from e
            if fd or not msg.is_fd:
                return msg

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


def datagram_template(arbitration_id: int, is_fd: bool, length: int) -> tuple[bytes, bytes]:
    """(before, after): `pack_message` of the frame an encoder makes of `length` payload bytes
    is before + payload + after (the payload is the one msgpack bin in it, `length` < 256)."""
    ref = pack_message(can.Message(0.0, arbitration_id, False, False, False, None, None,
                                   bytes(length), is_fd, True, is_fd))
    key = b"\xa4data\xc4" + bytes((length,))
    at = ref.index(key) + len(key)
    return ref[:at], ref[at + length:]


def open_python_can_bus(**kwargs) -> can.BusABC:
    """`can.Bus(**kwargs)`; for `udp_multicast` an `OwnFramesDroppedBus` (module docstring)."""
    if kwargs.get("interface") != UDP_MULTICAST:
        return can.Bus(**kwargs)
    kwargs = dict(kwargs)
    kwargs.pop("interface")
    kwargs.pop("receive_own_messages", None)
    return OwnFramesDroppedBus(**kwargs)
