"""Two processes exchanging frames on `udp_multicast` inside a private network namespace.

    python -m tests.sim.netns_peers drive N      -> one JSON line (see `drive`)

`drive` makes the namespace (`rtctl.sim.netns.open_private_netns`), starts an echo peer and a
client in it through the namespace's `nsenter` prefix, and reports what the client measured.
Both peers open the bus through the controller's own `open_bus`, so the namespace guard runs
exactly as in `rtctl run`. The peers run as `python -m tests.sim.netns_peers echo|client N`.
A multicast member also receives its own frames; the bus drops them (`rtctl.host.multicast_bus`),
and the client reports any of its own it was handed. The client sends and reads on the bus's
hot paths (`raw_sender`, `poll_nowait`: the loop's), the echo peer on python-can's own (`send`,
`recv`), so each end reads what the other way of sending wrote.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

#: Arbitration IDs of the ping (client -> echo), the pong (echo -> client) and the end.
PING, PONG, END = 0x101, 0x102, 0x103
#: How long a peer waits for one frame before it gives up [s]; the echo peer waits longer
#: for the first (the client is still importing the controller then).
WAIT_S = 5.0
FIRST_WAIT_S = 120.0


def _bus():
    from rtctl.config import load_config
    from rtctl.host.netns import GROUP
    from rtctl.runtime.daemon import open_bus

    return open_bus(load_config(), "udp_multicast", GROUP)


#: Frames of the reader's own sending ID it was handed (the bus drops its own frames).
OWN_SEEN = {"n": 0}


def _next(bus, ids: tuple[int, ...], wait_s: float = WAIT_S, own: int = -1,
          nowait: bool = False):
    """The next frame with one of `ids` (others skipped; one with the reader's own sending
    ID `own` counted in OWN_SEEN), None after `wait_s` without one; read with `recv`, or with
    `nowait` by spinning on the bus's non-blocking `poll_nowait` (the loop's hot path)."""
    deadline = time.monotonic() + wait_s
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.poll_nowait() if nowait else bus.recv(left)
        if msg is not None and msg.arbitration_id == own:
            OWN_SEEN["n"] += 1
        if msg is not None and msg.arbitration_id in ids:
            return msg
    return None


def echo() -> int:
    """Answer each PING with a PONG carrying the same data, until END or silence."""
    import can

    bus = _bus()
    print("up", flush=True)
    try:
        msg = _next(bus, (PING, END), FIRST_WAIT_S)
        while msg is not None and msg.arbitration_id == PING:
            bus.send(can.Message(arbitration_id=PONG, data=msg.data, is_extended_id=False))
            msg = _next(bus, (PING, END))
    finally:
        bus.shutdown()
    return 0


def client(n: int) -> int:
    """Send `n` PINGs one at a time (sequence number in the data), time each PONG; print
    {"sent", "matched", "rtt_us": sorted round trips, "interfaces"} as one JSON line."""
    import can

    from rtctl.host.netns import interfaces_here

    bus = _bus()
    send_ping = bus.raw_sender(PING, False)
    rtt_us, matched = [], 0
    try:
        for i in range(n):
            data = i.to_bytes(4, "little")
            t0 = time.perf_counter_ns()
            send_ping(data)
            msg = _next(bus, (PONG,), own=PING, nowait=True)
            if msg is None:
                break
            rtt_us.append((time.perf_counter_ns() - t0) * 1e-3)
            matched += bytes(msg.data) == data
        bus.send(can.Message(arbitration_id=END, data=b"", is_extended_id=False))
    finally:
        bus.shutdown()
    print(json.dumps({"sent": n, "matched": matched, "rtt_us": sorted(rtt_us),
                      "interfaces": interfaces_here(), "own_seen": OWN_SEEN["n"]}), flush=True)
    return 0


def drive(n: int) -> int:
    """Namespace, echo peer, client; prints the client's JSON plus "privileged" and
    "netns_error" (the reason when no namespace could be made: then nothing else ran)."""
    from rtctl.sim.netns import NetnsUnavailable, open_private_netns

    try:
        ns = open_private_netns()
    except NetnsUnavailable as e:
        print(json.dumps({"netns_error": str(e)}), flush=True)
        return 0
    peer = None
    try:
        run = [*ns.enter, sys.executable, "-m", "tests.sim.netns_peers"]
        peer = subprocess.Popen([*run, "echo"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        if peer.stdout.readline().strip() != "up":
            print(json.dumps({"error": f"echo peer did not start: {peer.stderr.read()}"}))
            return 1
        done = subprocess.run([*run, "client", str(n)], capture_output=True, text=True,
                              timeout=120)
        if done.returncode != 0:
            print(json.dumps({"error": f"client exited {done.returncode}: {done.stderr}"}))
            return 1
        out = json.loads(done.stdout.strip().splitlines()[-1])
        out.update(privileged=ns.privileged, echo_rc=peer.wait(30))
        print(json.dumps(out), flush=True)
        return 0
    finally:
        if peer is not None and peer.poll() is None:
            peer.kill()
            peer.wait(10)
        ns.close()


def main(argv: list[str]) -> int:
    role, n = argv[0], int(argv[1]) if len(argv) > 1 else 0
    return {"echo": lambda: echo(), "client": lambda: client(n), "drive": lambda: drive(n)}[
        role]()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
