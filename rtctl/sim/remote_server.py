"""A python-can-remote server on 127.0.0.1 that binds its own port and reports it.

`python -m can_remote -p PORT` needs a port number chosen beforehand; picking one by binding
port 0, closing that socket and passing the number on is a race (another process may take
the port in between, and the server then fails or, worse, a stranger's server answers).
Here the server binds port 0 itself and prints the port it holds, from the socket that then
serves, as its first line on stdout:

    python -m rtctl.sim.remote_server --channel NAME
    -> "listening ws://127.0.0.1:PORT/"

`start_remote_server` starts that child and reads the line. The server only ever listens on
127.0.0.1 (there is no option for another address), on python-can's in-process `virtual`
interface, so no frame leaves loopback.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
from pathlib import Path

#: What the server prints once it listens; the URL follows.
READY_PREFIX = "listening "


class RemoteServerError(RuntimeError):
    """The server could not be started (python-can-remote missing, or it exited)."""


def start_remote_server(channel: str, stderr_path: Path | None = None,
                        timeout_s: float = 15.0) -> tuple[subprocess.Popen, str]:
    """Start the server as a child process: (process, ws URL). The URL's port is the one the
    child's listening socket holds (no bind-close-reuse race). Raises RemoteServerError when
    it does not report within `timeout_s` (the child is killed then)."""
    err = open(stderr_path, "w") if stderr_path is not None else subprocess.DEVNULL
    try:
        proc = subprocess.Popen([sys.executable, "-m", "rtctl.sim.remote_server", "--channel",
                                 channel], stdout=subprocess.PIPE, stderr=err, text=True)
    finally:
        if stderr_path is not None:
            err.close()
    line = first_line(proc, timeout_s)
    if not line.startswith(READY_PREFIX):
        proc.kill()
        proc.wait(10)
        where = f" (see {stderr_path})" if stderr_path is not None else ""
        raise RemoteServerError(f"the python-can-remote server on 127.0.0.1 did not start: "
                                f"{line.strip() or 'no output'}{where}")
    return proc, line[len(READY_PREFIX):].strip()


def first_line(proc: subprocess.Popen, timeout_s: float) -> str:
    """The child's first stdout line, or '' if it exits or stays silent for `timeout_s`."""
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return got[0] if got else ""


def serve(channel: str) -> int:
    """Bind 127.0.0.1:0, report the port, serve until SIGTERM/SIGINT (exit 0)."""
    try:
        from can_remote.server import RemoteServer
    except ImportError:
        print("python-can-remote is not installed: pip install python-can-remote",
              file=sys.stderr)
        return 69                                        # EX_UNAVAILABLE
    server = RemoteServer("127.0.0.1", 0, bustype="virtual", channel=channel)
    host, port = server.server_address[:2]
    print(f"{READY_PREFIX}ws://{host}:{port}/", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rtctl.sim.remote_server",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--channel", required=True, help="name of the virtual CAN channel")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, signal.default_int_handler)   # SIGTERM: close and exit 0
    return serve(args.channel)


if __name__ == "__main__":
    sys.exit(main())
