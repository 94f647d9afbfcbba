"""A private network namespace for the realtime session's two processes.

`open_private_netns()` starts a small holder process in a new network namespace
(`unshare --net`, plus `--map-root-user` when not root) that brings up the loopback
interface with multicast and a 224.0.0.0/4 route on it:

    ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo

checks that `lo` is the namespace's only interface (`rtctl.host.netns`), reports `ready` on
stdout and then waits for its stdin to close. Each child of the session is started inside
that namespace through `nsenter --target HOLDER --net` (with `--user --preserve-credentials`
in the unprivileged case), so python-can's `udp_multicast` frames between the two stay in
the namespace: it has no interface that leads off the machine.

When the holder exits (its stdin closed by `PrivateNetns.close`, or its parent gone) and the
children have exited, the kernel frees the namespace. `NetnsUnavailable` says why a
namespace could not be made (a tool missing, user namespaces or `unshare` refused).

    python -m rtctl.sim.netns hold --ip /usr/sbin/ip    (run by open_private_netns only)
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass

from rtctl.host import netns as guard
from rtctl.sim.remote_server import first_line

#: What the holder prints once the namespace is ready; anything else is an error text.
READY = "ready"
#: The commands that set up loopback multicast inside the new namespace.
SETUP = (("link", "set", "lo", "up"), ("link", "set", "lo", "multicast", "on"),
         ("route", "add", "224.0.0.0/4", "dev", "lo"))


class NetnsUnavailable(RuntimeError):
    """No private network namespace here; the message says why."""


@dataclass
class PrivateNetns:
    """A live namespace: its holder process and the argv prefix that runs a command in it."""

    holder: subprocess.Popen
    enter: tuple[str, ...]
    privileged: bool

    def close(self, timeout_s: float = 5.0) -> None:
        """Let the holder exit (stdin closed); kill it if it does not within `timeout_s`."""
        if self.holder.poll() is None:
            try:
                self.holder.stdin.close()
                self.holder.wait(timeout_s)
            except (OSError, subprocess.TimeoutExpired):
                self.holder.kill()
                self.holder.wait(timeout_s)


def tools() -> dict[str, str]:
    """Paths of unshare, nsenter and ip; NetnsUnavailable naming the missing ones."""
    found = {name: shutil.which(name) or shutil.which(name, path="/usr/sbin:/sbin")
             for name in ("unshare", "nsenter", "ip")}
    missing = [name for name, path in found.items() if not path]
    if missing:
        raise NetnsUnavailable(f"{' and '.join(missing)} not found (util-linux and iproute2 "
                               f"provide them)")
    return found


def open_private_netns(timeout_s: float = 10.0) -> PrivateNetns:
    """Create the namespace and its holder (see the module docstring); NetnsUnavailable if
    a tool is missing, `unshare` is refused, or the namespace is not loopback-only."""
    paths = tools()
    privileged = os.geteuid() == 0
    user = () if privileged else ("--map-root-user",)
    argv = [paths["unshare"], "--net", *user, "--", sys.executable, "-m", "rtctl.sim.netns",
            "hold", "--ip", paths["ip"]]
    holder = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    line = first_line(holder, timeout_s)
    if line.strip() != READY:
        if holder.poll() is None:
            holder.kill()
        holder.wait(timeout_s)
        err = " ".join(holder.stderr.read().split())
        raise NetnsUnavailable(f"`unshare --net{' --map-root-user' if user else ''}` did not "
                               f"give a private namespace: {err or line.strip() or 'no output'}")
    enter = (paths["nsenter"], f"--target={holder.pid}", "--net",
             *(() if privileged else ("--user", "--preserve-credentials")), "--")
    return PrivateNetns(holder, enter, privileged)


def hold(ip: str) -> int:
    """Inside the new namespace: set up lo, verify, report READY, wait for stdin's EOF."""
    for args in SETUP:
        done = subprocess.run([ip, *args], capture_output=True, text=True)
        if done.returncode != 0:
            print(f"`ip {' '.join(args)}` failed: {done.stderr.strip()}", file=sys.stderr)
            return 69                                     # EX_UNAVAILABLE
    problem = guard.current_namespace_problem()
    if problem:
        print(f"the new namespace is not private: {problem}", file=sys.stderr)
        return 69
    print(READY, flush=True)
    try:
        sys.stdin.read()                                  # until the parent closes it
    except KeyboardInterrupt:                             # Ctrl-C reaches the whole group
        pass
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rtctl.sim.netns",
                                     description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("hold", help="set up lo in this (new) namespace and hold it open")
    p.add_argument("--ip", default="ip", help="path of iproute2's ip")
    args = parser.parse_args(argv)
    return hold(args.ip)


if __name__ == "__main__":
    sys.exit(main())
