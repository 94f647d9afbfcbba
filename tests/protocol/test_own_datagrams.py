"""`udp_multicast` without the sender's own frames: the memory of sent datagrams
(`rtctl.host.multicast_bus.OwnDatagrams`) and the bus built on it, and its hot paths (the
datagram from a template, the poll without select), without a socket or with a stand-in for
one (the real group is exercised between two processes in tests/sim/test_realtime_netns.py)."""

import socket
import struct

import can
import numpy as np
import pytest
from can.interfaces.udp_multicast.bus import SO_TIMESTAMPNS
from can.interfaces.udp_multicast.utils import pack_message

from rtctl.host.multicast_bus import (
    OWN_MEMORY,
    OwnDatagrams,
    OwnFramesDroppedBus,
    datagram_template,
)
from rtctl.protocol import (
    FrameEncoder,
    MessageKind,
    frame_sender,
    load_protocol,
    nonblocking_poll,
)


def _datagram(arb: int, data: bytes) -> bytes:
    return pack_message(can.Message(arbitration_id=arb, data=data, is_extended_id=False,
                                    timestamp=0.0))


def test_each_sent_datagram_is_recognised_once_and_a_peer_s_never():
    own = OwnDatagrams()
    a, b = _datagram(0x100, b"\x01\x02"), _datagram(0x100, b"\x01\x03")
    peer = _datagram(0x181, b"\x01\x02")                  # same data, the peer's ID
    own.sent(a)
    own.sent(a)                                           # the same bytes twice
    own.sent(b)
    assert not own.is_own(peer)
    assert own.is_own(a) and own.is_own(b) and own.is_own(a)
    assert not own.is_own(a)                              # each comes back once
    assert own.dropped == 3 and len(own) == 0


def test_memory_is_bounded_and_forgets_the_oldest():
    own = OwnDatagrams(memory=8)
    sent = [_datagram(0x100, bytes([i])) for i in range(20)]
    for d in sent:
        own.sent(d)
    assert len(own) == 8
    assert not any(own.is_own(d) for d in sent[:12])      # forgotten: reach the reader
    assert all(own.is_own(d) for d in sent[12:])
    assert OWN_MEMORY >= 64                               # several cycles' frames


class _Loopback:
    """The group as a member sees it: every datagram sent comes back, in order."""

    def __init__(self):
        self.queue = []

    def send(self, data, timeout=None):
        self.queue.append(data)

    def recv(self, timeout=None):
        return (self.queue.pop(0), ("127.0.0.1", 0), 1.5) if self.queue else None

    def shutdown(self):
        pass


@pytest.fixture
def bus():
    b = OwnFramesDroppedBus.__new__(OwnFramesDroppedBus)
    can.BusABC.__init__(b, channel="test")
    b._multicast = _Loopback()
    b._can_protocol = can.CanProtocol.CAN_FD
    b.own = OwnDatagrams()
    return b


def test_the_bus_reads_only_the_peer_s_frames(bus):
    mine = can.Message(arbitration_id=0x100, data=b"\x05" * 8, is_extended_id=False)
    bus.send(mine)
    bus._multicast.send(_datagram(0x181, b"\x07" * 8))   # the peer's, after ours
    bus.send(mine)
    got = bus.recv(0.0)
    assert got is not None and got.arbitration_id == 0x181 and bytes(got.data) == b"\x07" * 8
    assert got.timestamp == 1.5
    assert bus.recv(0.0) is None                           # our second frame: dropped too
    assert bus.own.dropped == 2


# ------------------------------------------------- hot paths: raw sender and poll_nowait
class _Socket:
    """The socket calls the hot paths make: sendto with flags, recvmsg with MSG_DONTWAIT."""

    def __init__(self):
        self.sent, self.queue, self.full = [], [], False

    def sendto(self, data, flags, dest):
        assert flags == socket.MSG_DONTWAIT and dest == ("239.255.82.84", 43113)
        if self.full:
            raise BlockingIOError
        self.sent.append(data)
        return len(data)

    def recvmsg(self, size, anc_size, flags):
        assert flags == socket.MSG_DONTWAIT and size >= 64
        if not self.queue:
            raise BlockingIOError
        data, (sec, nsec) = self.queue.pop(0)
        return data, [(socket.SOL_SOCKET, SO_TIMESTAMPNS, struct.pack("@ll", sec, nsec))], 0, None


@pytest.fixture
def sock_bus():
    b = OwnFramesDroppedBus.__new__(OwnFramesDroppedBus)
    can.BusABC.__init__(b, channel="test")
    mc = b._multicast = _Loopback()
    mc._socket, mc._send_destination = _Socket(), ("239.255.82.84", 43113)
    mc.timestamp_nanosecond, mc.max_buffer = True, 4096
    mc.received_ancillary_buffer_size = socket.CMSG_SPACE(struct.calcsize("@ll"))
    mc.received_timestamp_struct = "@ll"
    b._can_protocol = can.CanProtocol.CAN_FD
    b.own = OwnDatagrams()
    return b


def _encoders():
    for fd in (False, True):
        protocol = load_protocol(fd=fd)
        for kind in MessageKind:
            yield FrameEncoder(protocol, kind)


@pytest.mark.parametrize("length", [0, 1, 8, 12, 16, 20, 32, 48, 64])
def test_the_template_is_python_can_s_datagram_byte_for_byte(length):
    rng = np.random.default_rng(length)
    for enc in _encoders():
        data = bytes(rng.integers(0, 256, length, dtype=np.uint8))
        before, after = datagram_template(enc.arbitration_id, enc.is_fd, length)
        assert before + data + after == pack_message(enc.message(data)), (enc.names, length)


def test_raw_sender_sends_what_send_would_and_remembers_it(sock_bus):
    for enc in _encoders():
        send = frame_sender(sock_bus, enc)
        for data in (bytes(range(8)), bytes(range(20)), bytes(range(64))):
            if not enc.is_fd and len(data) > 8:
                continue
            send(data)
            assert sock_bus._multicast._socket.sent[-1] == pack_message(enc.message(data))
            assert sock_bus.own.is_own(sock_bus._multicast._socket.sent[-1])
    sock_bus._multicast._socket.full = True
    with pytest.raises(can.CanTimeoutError):
        frame_sender(sock_bus, enc)(bytes(8))


def test_raw_sender_refuses_fd_on_a_classic_bus(sock_bus):
    sock_bus._can_protocol = can.CanProtocol.CAN_20
    with pytest.raises(can.CanOperationError, match="CAN FD disabled"):
        sock_bus.raw_sender(0x181, True)


def test_poll_nowait_reads_the_peer_s_frames_past_its_own(sock_bus):
    s = sock_bus._multicast._socket
    poll = nonblocking_poll(sock_bus)
    assert poll == sock_bus.poll_nowait
    assert poll() is None                                  # nothing waiting
    mine = pack_message(can.Message(arbitration_id=0x100, data=b"\x05" * 8,
                                    is_extended_id=False))
    sock_bus.own.sent(mine)
    peer_fd = pack_message(can.Message(arbitration_id=0x182, data=bytes(range(16)),
                                       is_extended_id=False, is_fd=True))
    s.queue = [(mine, (7, 250_000_000)), (_datagram(0x181, b"\x07" * 8), (7, 500_000_000)),
               (peer_fd, (8, 0))]
    got = poll()
    assert got.arbitration_id == 0x181 and bytes(got.data) == b"\x07" * 8
    assert got.timestamp == 7.5 and not got.is_fd
    assert sock_bus.own.dropped == 1
    sock_bus._can_protocol = can.CanProtocol.CAN_20        # a classic bus reads FD past
    assert poll() is None and s.queue == []


def test_a_filtered_bus_is_polled_through_recv_which_applies_the_filters(sock_bus):
    sock_bus.set_filters([{"can_id": 0x181, "can_mask": 0x7FF}])
    s = sock_bus._multicast._socket
    sock_bus._multicast.queue = [_datagram(0x182, b"\x01" * 8), _datagram(0x181, b"\x02" * 8)]
    poll = nonblocking_poll(sock_bus)
    assert poll != sock_bus.poll_nowait
    assert poll() is None              # python-can's recv(0): the 0x182 frame filtered out
    got = poll()
    assert got is not None and got.arbitration_id == 0x181
    assert sock_bus._multicast.queue == [] and s.queue == []   # nothing read by recvmsg
