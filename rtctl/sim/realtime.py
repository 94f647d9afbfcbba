"""`rtctl sim --realtime`: controller and emulator as separate processes on a real bus.

The bus is one that works on the machine at hand without further flags: SocketCAN `vcan0`
where the kernel has AF_CAN and the interface exists, otherwise python-can-remote with its
server bound to 127.0.0.1 (nothing leaves loopback). `--interface`/`--channel` choose
explicitly. The two processes are `plant-sim serve` and `rtctl run --autostart`, exactly as
an operator would start them; the session ends when the schedule is done.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from rtctl.config import Config, config_to_toml
from rtctl.host.exitcodes import EX_UNAVAILABLE
from rtctl.sim import remote_server


class RealtimeError(RuntimeError):
    def __init__(self, message: str, exit_code: int = EX_UNAVAILABLE) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def socketcan_available(channel: str = "vcan0") -> bool:
    """True when an AF_CAN socket can be bound to `channel` here."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError):
        return False
    try:
        s.bind((channel,))
        return True
    except OSError:
        return False
    finally:
        s.close()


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


def choose_bus(interface: str | None, channel: str | None, log_dir: Path):
    """(interface, channel, helper process or None) for this machine."""
    if interface:
        return interface, channel or "vcan0", None
    if socketcan_available("vcan0"):
        return "socketcan", "vcan0", None
    proc, url = start_remote_server(log_dir)
    return "remote", url, proc


#: Said when no CAN interface exists and the session runs over the loopback websocket bus.
WEBSOCKET_NOTE = (
    "note: no SocketCAN here, so the session runs over python-can-remote on 127.0.0.1: each "
    "frame takes ~0.2-0.5 ms and the two processes run at an arbitrary phase, so at "
    "{rate:g} Hz the commands land 1-2 periods late and the loop may fault (innovation). "
    "What this transport carries: --set loop.rate_hz=500 --set design.delay_s=0.002 "
    "--set reference.rpm=600; tracking at full rate needs SocketCAN or a CAN FD adapter.")


def run_realtime(cfg: Config, schedule_path: Path, log_dir: Path, *, controller: str,
                 interface: str | None, channel: str | None, say) -> dict:
    """Run one realtime session; returns paths and both processes' exit codes."""
    log_dir.mkdir(parents=True, exist_ok=True)
    cfg_file = log_dir / "config.toml"
    cfg_file.write_text(config_to_toml(cfg))
    iface, chan, helper = choose_bus(interface, channel, log_dir)
    say(f"realtime bus: {iface} {chan}")
    if helper is not None:
        say(WEBSOCKET_NOTE.format(rate=cfg.loop.rate_hz, period_s=1.0 / cfg.loop.rate_hz))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    emu = ctl = None
    try:
        emu = subprocess.Popen([sys.executable, "-m", "plant_sim.cli", "serve", "--config",
                                str(cfg_file), "--interface", iface, "--channel", chan,
                                "--log", str(log_dir / "emulator")],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               env=env)
        line = emu.stderr.readline()
        if "serving on" not in line:
            raise RealtimeError(f"plant-sim serve did not start: {line.strip()}")
        limit = cfg.reference.duration_s + 30.0
        ctl = subprocess.Popen([sys.executable, "-m", "rtctl.cli", "run", "--config",
                                str(cfg_file), "--schedule", str(schedule_path), "--interface",
                                iface, "--channel", chan, "--log", str(log_dir), "--autostart",
                                "--controller", controller, "--socket",
                                str(_socket_path()), "--max-seconds", str(limit)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=env)
        out = _follow(ctl, say, cfg)
        ctl_rc = ctl.wait(timeout=60)
    finally:
        for proc in (ctl, emu):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
        if helper is not None:
            helper.terminate()
            helper.wait(timeout=10)
    if ctl_rc != 0:
        raise RealtimeError(f"rtctl run exited {ctl_rc}: {ctl.stderr.read().strip()}", 1)
    (ctl_log,) = sorted(log_dir.glob("rtctl-*.mcap"))[:1] or [None]
    truth = sorted((log_dir / "emulator").glob("*.mcap"))
    if ctl_log is None or not truth:
        raise RealtimeError(f"realtime session left no logs in {log_dir}", 1)
    final = log_dir / "controller.mcap"
    shutil.move(ctl_log, final)
    shutil.move(truth[0], log_dir / "truth.mcap")
    return {"controller_log": final, "truth_log": log_dir / "truth.mcap", "output": out,
            "bus": f"{iface} {chan}"}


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
