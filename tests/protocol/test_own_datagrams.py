"""`udp_multicast` without the sender's own frames: the memory of sent datagrams
(`rtctl.host.multicast_bus.OwnDatagrams`) and the bus built on it, without a socket (the
real group is exercised between two processes in tests/sim/test_realtime_netns.py)."""

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from rtctl.host.multicast_bus import OWN_MEMORY, OwnDatagrams, OwnFramesDroppedBus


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
