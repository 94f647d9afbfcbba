"""python-can's `udp_multicast` interface, allowed only inside a private network namespace.

`udp_multicast` sends each frame as a UDP datagram to a multicast group, on whatever interface
the kernel routes that group to. In a machine's own network namespace that is its network
card: the frames would go out onto the machine's network. So both programs open it only after
verifying that the calling process's network namespace has no interface but the loopback `lo`
(the interface list is the kernel's for the caller's namespace, `if_nameindex(3)`); anywhere
else the bus is refused before a socket exists, and nothing is sent.

Such a namespace is made by `unshare --net` (`rtctl sim --realtime` does it itself, see
`rtctl.sim.netns`) or `ip netns add`, then `ip link set lo up`, `ip link set lo multicast on`,
`ip route add 224.0.0.0/4 dev lo`. The project's group and port are its own (an IPv4
local-scope group, 239.255.0.0/16, RFC 2365) and only IPv4 groups are accepted; the datagrams
carry a TTL of 0, so even a misrouted one would not be forwarded beyond this host.

`bus_options(interface, channel)` is what both `open_bus` functions call: the extra `can.Bus`
keyword arguments for `udp_multicast` (port, TTL) once the checks pass, nothing for any other
interface.
"""

from __future__ import annotations

import ipaddress
import os
import socket
from collections.abc import Sequence

import can

#: python-can's name of the interface this module guards.
UDP_MULTICAST = "udp_multicast"
#: The project's multicast group: IPv4 local scope (239.255.0.0/16), "RT" = 82, 84.
GROUP = "239.255.82.84"
#: The project's UDP port for that group.
PORT = 48284
#: IPv4 time to live of every datagram: 0, delivered on this host only (multicast loopback).
TTL = 0
#: The one interface a private namespace may have.
LOOPBACK = "lo"


class NetnsRefused(can.CanInitializationError):
    """`udp_multicast` refused: not inside a loopback-only network namespace, or a channel
    that is not an IPv4 multicast group. A CanInitializationError, so that both programs'
    bus openers report it as an unavailable bus (exit 69)."""


def interfaces_here() -> list[str]:
    """Names of the network interfaces of this process's network namespace."""
    return [name for _, name in socket.if_nameindex()]


def namespace_problem(names: Sequence[str], own_netns_ino: int | None = None,
                      init_netns_ino: int | None = None) -> str | None:
    """Why a namespace with interfaces `names` is not a private loopback-only one, or None.

    `own_netns_ino`/`init_netns_ino` are the inode numbers of this process's and of PID 1's
    network namespace when they can be read (None otherwise): equal means the machine's own
    namespace, refused even if it happens to list only `lo`."""
    others = sorted(n for n in names if n != LOOPBACK)
    if others:
        return (f"this process's network namespace has the interfaces {', '.join(others)} "
                f"besides {LOOPBACK}, so multicast frames could leave the machine")
    if LOOPBACK not in names:
        return f"this process's network namespace has no {LOOPBACK} interface"
    if own_netns_ino is not None and own_netns_ino == init_netns_ino:
        return "this process runs in the machine's own network namespace (that of PID 1)"
    return None


def _netns_ino(pid: str) -> int | None:
    """Inode of /proc/PID/ns/net, or None where it cannot be read (e.g. PID 1 as a user)."""
    try:
        return os.stat(f"/proc/{pid}/ns/net").st_ino
    except OSError:
        return None


def current_namespace_problem() -> str | None:
    """`namespace_problem` for this process, as the kernel reports it now."""
    return namespace_problem(interfaces_here(), _netns_ino("self"), _netns_ino("1"))


def channel_problem(channel: str) -> str | None:
    """Why `channel` is not an IPv4 multicast group literal (no name lookups), or None."""
    try:
        address = ipaddress.IPv4Address(channel)
    except ValueError:
        return (f"channel {channel!r} is not an IPv4 address (IPv6 groups and host names are "
                f"not accepted)")
    if not address.is_multicast:
        return f"channel {channel} is not an IPv4 multicast group (224.0.0.0/4)"
    return None


def bus_options(interface: str, channel: str) -> dict:
    """Extra `can.Bus` keyword arguments for `interface`/`channel`: for `udp_multicast` the
    project's port and TTL 0, after checking the channel and this process's namespace;
    `{}` for every other interface. Raises NetnsRefused (before any socket is made)."""
    if interface != UDP_MULTICAST:
        return {}
    problem = channel_problem(channel) or current_namespace_problem()
    if problem:
        raise NetnsRefused(
            f"udp_multicast refused: {problem}. It may run only inside a private network "
            f"namespace whose only interface is {LOOPBACK}: `rtctl sim --realtime` makes one "
            f"itself; by hand, see the README's realtime section (`unshare --net` or "
            f"`ip netns add rtctl`, then lo up, multicast on, route 224.0.0.0/4 dev lo), "
            f"channel {GROUP}")
    return {"port": PORT, "hop_limit": TTL}
