"""`rtctl sim --realtime`: controller and emulator as separate processes on a real bus.

The bus is the first that works on the machine at hand without further flags:

1. SocketCAN `vcan0`, where the kernel has AF_CAN and the interface exists;
2. python-can's `udp_multicast` on the project's IPv4 group, with both processes inside a
   private network namespace whose only interface is `lo` (`rtctl.sim.netns` makes it with
   `unshare --net`; both programs refuse `udp_multicast` anywhere else, `rtctl.host.netns`),
   so nothing leaves the namespace; tens of microseconds a frame;
3. python-can-remote with its server bound to 127.0.0.1 (~0.2-0.5 ms a frame).

Each bus passed over is named with its reason in the progress output and in the report's
"bus" entry. `--interface`/`--channel` choose explicitly (`--interface udp_multicast` still
gets a private namespace). The two processes are `plant-sim serve` and `rtctl run
--autostart`, exactly as an operator would start them; the session ends when the schedule is
done.

A `udp_multicast` bus delivers every frame to each member of the group, the sender included
(python-can does not implement `receive_own_messages=False` there): both ends open it as
`rtctl.host.multicast_bus.OwnFramesDroppedBus`, which drops its own datagrams before
unpacking them, as a CAN controller does.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from rtctl.config import Config, config_to_toml
from rtctl.host import netns as guard
from rtctl.host.exitcodes import EX_UNAVAILABLE
from rtctl.sim import remote_server
from rtctl.sim.netns import NetnsUnavailable, PrivateNetns, open_private_netns


class RealtimeError(RuntimeError):
    def __init__(self, message: str, exit_code: int = EX_UNAVAILABLE) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def socketcan_problem(channel: str = "vcan0") -> str | None:
    """Why no AF_CAN socket can be bound to `channel` here, or None when one can."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError):
        return "no AF_CAN in this kernel (SocketCAN unavailable)"
    try:
        s.bind((channel,))
        return None
    except OSError as e:
        return f"cannot bind {channel}: {e.strerror or e}"
    finally:
        s.close()


def socketcan_available(channel: str = "vcan0") -> bool:
    """True when an AF_CAN socket can be bound to `channel` here."""
    return socketcan_problem(channel) is None


@dataclass
class ChosenBus:
    """The bus a session runs on, what starting a child on it takes, and what was passed over.

    `kind` is "vcan0", "udp_multicast-netns", "remote-websocket" or, for an interface given
    explicitly, "explicit"; `enter` is the argv prefix that starts a child on it (nsenter into
    the private namespace, or nothing); `passed_over` names each faster bus not used and why."""

    kind: str
    interface: str
    channel: str
    enter: tuple[str, ...] = ()
    helper: subprocess.Popen | None = None
    netns: PrivateNetns | None = None
    namespace: str = ""
    passed_over: dict[str, str] = field(default_factory=dict)

    def report(self) -> dict:
        """What the session report records under "bus"."""
        out = {"kind": self.kind, "interface": self.interface, "channel": self.channel,
               "passed_over": dict(self.passed_over)}
        if self.interface == guard.UDP_MULTICAST:
            out.update(port=guard.PORT, ttl=guard.TTL, namespace=self.namespace)
        return out

    def close(self) -> None:
        """Stop the helper server and let the namespace go (children have exited by now)."""
        if self.helper is not None:
            self.helper.terminate()
            self.helper.wait(timeout=10)
        if self.netns is not None:
            self.netns.close()


def start_remote_server(log_dir: Path) -> tuple[subprocess.Popen, str]:
    """A python-can-remote server bound to 127.0.0.1 on a port it chose itself and reported
    (no bind-close-reuse race): (process, ws URL)."""
    try:
        import can_remote  # noqa: F401
    except ImportError:
        raise RealtimeError("no SocketCAN here and python-can-remote is not installed: "
                            "pip install python-can-remote, or pass --interface/--channel"
                            ) from None
    try:
        return remote_server.start_remote_server(f"rtctl-sim-{os.getpid()}",
                                                 log_dir / "can_remote.log")
    except remote_server.RemoteServerError as e:
        raise RealtimeError(str(e)) from None


def udp_multicast_netns(passed_over: dict[str, str]) -> ChosenBus:
    """python-can `udp_multicast` on the project's group inside a private network namespace:
    this process's own when it already is one (`ip netns exec`), else a new one. Raises
    NetnsUnavailable saying why not."""
    if importlib.util.find_spec("msgpack") is None:
        raise NetnsUnavailable("msgpack (needed by python-can's udp_multicast) is not "
                               "installed: pip install msgpack")
    here = guard.current_namespace_problem()
    if here is None:
        return ChosenBus("udp_multicast-netns", guard.UDP_MULTICAST, guard.GROUP,
                         namespace="this process's (loopback only)", passed_over=passed_over)
    ns = open_private_netns()
    how = "unshare --net" + ("" if ns.privileged else " --map-root-user")
    return ChosenBus("udp_multicast-netns", guard.UDP_MULTICAST, guard.GROUP, enter=ns.enter,
                     netns=ns, namespace=f"new ({how}; lo only)", passed_over=passed_over)


def choose_bus(interface: str | None, channel: str | None, log_dir: Path) -> ChosenBus:
    """The bus for this machine: an explicit --interface as given (`udp_multicast` inside a
    private namespace), else vcan0, else udp_multicast in a private network namespace, else
    python-can-remote on 127.0.0.1; each bus passed over is named with its reason."""
    if interface == guard.UDP_MULTICAST:
        try:
            bus = udp_multicast_netns({})
        except NetnsUnavailable as e:
            raise RealtimeError(f"--interface udp_multicast: no private network namespace: "
                                f"{e}") from None
        bus.channel = channel or guard.GROUP
        return bus
    if interface:
        return ChosenBus("explicit", interface, channel or "vcan0")
    passed_over = {}
    problem = socketcan_problem("vcan0")
    if problem is None:
        return ChosenBus("vcan0", "socketcan", "vcan0")
    passed_over["vcan0"] = problem
    try:
        return udp_multicast_netns(passed_over)
    except NetnsUnavailable as e:
        passed_over["udp_multicast-netns"] = str(e)
    proc, url = start_remote_server(log_dir)
    return ChosenBus("remote-websocket", "remote", url, helper=proc, passed_over=passed_over)


#: Said when the session runs over the loopback websocket bus.
WEBSOCKET_NOTE = (
    "note: the session runs over python-can-remote on 127.0.0.1: each "
    "frame takes ~0.2-0.5 ms and the two processes run at an arbitrary phase, so at "
    "{rate:g} Hz the commands land 1-2 periods late and the loop may fault (innovation). "
    "What this transport carries: --set loop.rate_hz=500 --set design.delay_s=0.002 "
    "--set reference.rpm=600; tracking at full rate needs SocketCAN, udp_multicast in a "
    "private network namespace, or a CAN FD adapter.")


def run_realtime(cfg: Config, schedule_path: Path, log_dir: Path, *, controller: str,
                 interface: str | None, channel: str | None, say) -> dict:
    """Run one realtime session; returns the two logs' paths, the daemon's output and the
    bus that ran (`ChosenBus.report`)."""
    log_dir.mkdir(parents=True, exist_ok=True)
    cfg_file = log_dir / "config.toml"
    cfg_file.write_text(config_to_toml(cfg))
    bus = choose_bus(interface, channel, log_dir)
    for name, why in bus.passed_over.items():
        say(f"realtime bus: not {name}: {why}")
    say(f"realtime bus: {bus.kind} ({bus.interface} {bus.channel}"
        f"{', namespace ' + bus.namespace if bus.namespace else ''})")
    if bus.kind == "remote-websocket":
        say(WEBSOCKET_NOTE.format(rate=cfg.loop.rate_hz))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    emu = ctl = None
    try:
        emu = subprocess.Popen([*bus.enter, sys.executable, "-m", "plant_sim.cli", "serve",
                                "--config", str(cfg_file), "--interface", bus.interface,
                                "--channel", bus.channel, "--log", str(log_dir / "emulator"),
                                "--json"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=env)
        line = emu.stderr.readline()
        if "serving on" not in line:
            raise RealtimeError(f"plant-sim serve did not start: {line.strip()}")
        limit = cfg.reference.duration_s + 30.0
        ctl = subprocess.Popen([*bus.enter, sys.executable, "-m", "rtctl.cli", "run",
                                "--config", str(cfg_file), "--schedule", str(schedule_path),
                                "--interface", bus.interface, "--channel", bus.channel,
                                "--log", str(log_dir), "--autostart", "--controller",
                                controller, "--socket", str(_socket_path()), "--max-seconds",
                                str(limit)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=env)
        out = _follow(ctl, say, cfg)
        ctl_rc = ctl.wait(timeout=60)
    finally:
        ctl_err = _stop(ctl)[1] if ctl is not None else ""
        emu_out = _stop(emu)[0] if emu is not None else ""
        bus.close()
    if ctl_rc != 0:
        raise RealtimeError(f"rtctl run exited {ctl_rc}: {ctl_err.strip()}", 1)
    (ctl_log,) = sorted(log_dir.glob("rtctl-*.mcap"))[:1] or [None]
    truth = sorted((log_dir / "emulator").glob("*.mcap"))
    if ctl_log is None or not truth:
        raise RealtimeError(f"realtime session left no logs in {log_dir}", 1)
    final = log_dir / "controller.mcap"
    shutil.move(ctl_log, final)
    shutil.move(truth[0], log_dir / "truth.mcap")
    return {"controller_log": final, "truth_log": log_dir / "truth.mcap", "output": out,
            "bus": bus.report(), "emulator": emulator_report(emu_out)}


def _stop(proc: subprocess.Popen) -> tuple[str, str]:
    """SIGTERM `proc` if it still runs, wait (kill after 30 s); its remaining stdout and
    stderr."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=10)
    return out or "", err or ""


#: The emulator's figures the session report keeps (plant-sim serve --json).
EMULATOR_KEYS = ("cycles", "missed", "late_over_100us", "lateness_median_us",
                 "lateness_max_us", "work_median_us", "work_max_us", "commands",
                 "rejected_frames", "truth_periods_dropped", "syncs", "flywheel_periods",
                 "sync_late", "sync_backlog_median_us", "sync_backlog_max_us",
                 "sync_backlog_over_1ms", "samples_superseded", "late_commands")


def emulator_report(stdout: str) -> dict:
    """What `plant-sim serve --json` said about its realtime loop (its last JSON line): the
    periods it ran and missed, lateness and work; {} if it printed none."""
    for line in reversed(stdout.strip().splitlines()):
        try:
            data = json.loads(line)
        except ValueError:
            continue
        if isinstance(data, dict):
            return {k: data[k] for k in EMULATOR_KEYS if k in data}
    return {}


def _socket_path() -> Path:
    """A short control-socket path (AF_UNIX paths are limited to ~100 bytes)."""
    from rtctl.runtime.control_socket import default_socket_path
    return default_socket_path().with_name(f"sim-{os.getpid()}.sock")


def _follow(ctl: subprocess.Popen, say, cfg: Config) -> str:
    """Relay the daemon's transitions; stop it once the schedule is done or it faulted."""
    lines = []
    for line in ctl.stdout:
        lines.append(line)
        say(line.strip())
        if "-> DONE" in line or "-> FAULT" in line:
            time.sleep(cfg.safety.ramp_down_s + 0.05)
            ctl.send_signal(signal.SIGTERM)
    return "".join(lines)
