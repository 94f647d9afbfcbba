"""`udp_multicast` only inside a private network namespace: the guard's decision, its refusal
outside one (before any socket exists: nothing is sent), a frame round trip between two
processes inside one, and the bus `rtctl sim --realtime` picks and reports."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import pytest

from rtctl.host import netns as guard
from rtctl.host.exitcodes import EX_UNAVAILABLE
from tests.timing import within

#: A round trip is two sends, two wake-ups and two polls (tens of µs each on an idle machine);
#: a shared 2-core VM loses the CPU for > 1 ms at times, so the median's bound is loose.
RTT_P50_LIMIT_US = 2000.0
#: Frames of the round-trip test.
ROUND_TRIPS = 200


# ---------------------------------------------------------------- the guard's decision
@pytest.mark.parametrize("names, own, init, refused", [
    (["lo", "eth0"], 7, 8, "eth0"),                      # the machine's network card
    (["lo", "ifb0", "wlan0"], None, None, "ifb0, wlan0"),
    (["lo"], 5, 5, "machine's own"),                     # PID 1's namespace, even if lo only
    ([], 7, 8, "no lo"),
    (["lo"], 7, 8, None),                                # a private loopback-only namespace
    (["lo"], 7, None, None),                             # PID 1's namespace not readable
])
def test_namespace_decision(names, own, init, refused):
    problem = guard.namespace_problem(names, own, init)
    if refused is None:
        assert problem is None
    else:
        assert problem is not None and refused in problem, problem


@pytest.mark.parametrize("channel, ok", [
    (guard.GROUP, True), ("224.0.0.251", True),
    ("ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", False),   # python-can's default: IPv6
    ("127.0.0.1", False), ("localhost", False), ("rtctl", False), ("", False),
])
def test_channel_must_be_an_ipv4_group(channel, ok):
    assert (guard.channel_problem(channel) is None) is ok


def test_other_interfaces_get_no_options():
    assert guard.bus_options("virtual", "rtctl") == {}
    assert guard.bus_options("remote", "ws://127.0.0.1:1/") == {}


# ---------------------------------------------------------------- refused outside
@pytest.fixture
def inet_sockets(monkeypatch):
    """Every AF_INET/AF_INET6 socket made from here on (socket.socket spied on)."""
    made: list[int] = []
    real = socket.socket

    class Spy(real):
        def __init__(self, family=-1, *args, **kwargs):
            if family in (socket.AF_INET, socket.AF_INET6):
                made.append(family)
            super().__init__(family, *args, **kwargs)

    monkeypatch.setattr(socket, "socket", Spy)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM):      # the spy sees a socket
        pass
    assert made == [socket.AF_INET]
    made.clear()
    return made


def _outside_namespace() -> str:
    problem = guard.current_namespace_problem()
    if problem is None:
        pytest.skip("this test process already runs in a loopback-only network namespace")
    return problem


def test_controller_refuses_udp_multicast_outside_a_namespace(inet_sockets):
    from rtctl.config import load_config
    from rtctl.runtime.daemon import DaemonError, open_bus

    problem = _outside_namespace()
    with pytest.raises(DaemonError) as err:
        open_bus(load_config(), "udp_multicast", guard.GROUP)
    assert err.value.exit_code == EX_UNAVAILABLE
    assert "udp_multicast refused" in str(err.value) and problem in str(err.value)
    assert inet_sockets == [], "a socket was made before the refusal"


def test_emulator_refuses_udp_multicast_outside_a_namespace(inet_sockets):
    from plant_sim.cli import open_bus
    from rtctl.config import load_config
    from rtctl.host.cli import CommandError

    _outside_namespace()
    cfg = load_config(sets=['can.interface="udp_multicast"', f'can.channel="{guard.GROUP}"'])
    with pytest.raises(CommandError) as err:
        open_bus(cfg)
    assert err.value.exit_code == EX_UNAVAILABLE and "udp_multicast refused" in str(err.value)
    assert inet_sockets == []


def test_ipv6_group_refused_before_the_namespace_is_even_looked_at(inet_sockets, monkeypatch):
    monkeypatch.setattr(guard, "current_namespace_problem", lambda: None)   # as if private
    with pytest.raises(guard.NetnsRefused, match="not an IPv4 address"):
        guard.bus_options("udp_multicast", "ff15::1")
    assert guard.bus_options("udp_multicast", guard.GROUP) == {"port": guard.PORT,
                                                                "hop_limit": guard.TTL}
    assert inet_sockets == []


# ---------------------------------------------------------------- inside a namespace
@pytest.mark.realtime
def test_round_trip_between_two_processes_in_a_private_namespace():
    done = subprocess.run([sys.executable, "-m", "tests.sim.netns_peers", "drive",
                           str(ROUND_TRIPS)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    r = json.loads(done.stdout.strip().splitlines()[-1])
    if "netns_error" in r:
        pytest.skip(f"no private network namespace here: {r['netns_error']}")
    assert r["interfaces"] == ["lo"], r["interfaces"]        # what the peers saw
    assert r["sent"] == r["matched"] == len(r["rtt_us"]) == ROUND_TRIPS, r
    assert r["echo_rc"] == 0
    assert r["own_seen"] == 0, r          # its own PINGs never reach the reader
    p50 = r["rtt_us"][ROUND_TRIPS // 2]
    print(f"udp_multicast round trip in a namespace: p50 {p50:.0f} us, "
          f"p99 {r['rtt_us'][int(ROUND_TRIPS * 0.99)]:.0f} us")
    within(p50, RTT_P50_LIMIT_US, "udp_multicast round trip p50 [us]")


def test_namespace_holder_exits_when_closed():
    from rtctl.sim.netns import NetnsUnavailable, open_private_netns

    try:
        ns = open_private_netns()
    except NetnsUnavailable as e:
        pytest.skip(f"no private network namespace here: {e}")
    try:
        own = guard._netns_ino("self")
        assert own is not None and guard._netns_ino(str(ns.holder.pid)) != own
        assert ns.enter[-1] == "--" and f"--target={ns.holder.pid}" in ns.enter
    finally:
        ns.close()
    assert ns.holder.returncode == 0


def test_missing_tools_are_named(monkeypatch):
    from rtctl.sim import netns

    monkeypatch.setattr(netns.shutil, "which",
                        lambda name, path=None: None if name == "nsenter" else f"/bin/{name}")
    with pytest.raises(netns.NetnsUnavailable, match="nsenter not found"):
        netns.open_private_netns()


def test_a_refused_unshare_is_reported_with_its_words(tmp_path, monkeypatch):
    """`unshare` that refuses (here a stand-in that prints unshare's words and exits 1)."""
    from rtctl.sim import netns

    fake = tmp_path / "unshare"
    fake.write_text("#!/bin/sh\necho 'unshare: unshare failed: Operation not permitted' >&2\n"
                    "exit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(netns.shutil, "which", lambda name, path=None:
                        str(fake) if name == "unshare" else f"/usr/bin/{name}")
    with pytest.raises(netns.NetnsUnavailable, match="Operation not permitted"):
        netns.open_private_netns()
