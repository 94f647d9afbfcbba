"""`plant-sim serve` as its own process against a peer in this process.

Transports: python-can-remote (a websocket bridge; its server is started here bound to
127.0.0.1 only, nothing leaves loopback) and SocketCAN vcan0 where the kernel has AF_CAN
(detected by creating a socket; skipped with the reason otherwise).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import can
import pytest

from plant_sim.node import protocol_from_config
from plant_sim.truthlog import read_truth
from rtctl.config import load_config
from rtctl.protocol import (
    AmplifierMode,
    AmplifierState,
    AmplifierStatusFrame,
    FrameDecoder,
    TipPositionFrame,
    build_current_command,
    to_can_message,
)
from rtctl.sim.remote_server import start_remote_server

RATE = ("loop.rate_hz=500", "plant_sim.truth=design-model",   # a light truth in real time
        "plant_sim.hysteresis_points=32")


@pytest.fixture
def remote_server():
    """A python-can-remote server on 127.0.0.1 at the port it bound itself and reported."""
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    proc, url = start_remote_server(f"plant_sim_xp-{os.getpid()}")
    try:
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _socketcan_reason() -> str | None:
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as e:
        return f"no SocketCAN here: creating an AF_CAN socket fails ({e})"
    try:
        s.bind(("vcan0",))
    except OSError as e:
        return f"SocketCAN works but vcan0 is not available ({e})"
    finally:
        s.close()
    return None


def _run_session(tmp_path, interface: str, channel: str, duration_s: float = 1.5):
    """Start `plant-sim serve`, act as a controller for a while, SIGTERM it."""
    cfg = load_config(None, [*RATE])
    protocol = protocol_from_config(cfg)
    decoder = FrameDecoder(protocol)
    cmd = [sys.executable, "-m", "plant_sim.cli", "serve", "--interface", interface,
           "--channel", channel, "--log", str(tmp_path), "--json"]
    for s in RATE:
        cmd += ["--set", s]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    bus = can.Bus(interface=interface, channel=channel)
    tips, statuses, counter = [], [], 0
    try:
        assert "serving on" in proc.stderr.readline()
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            msg = bus.recv(0.05)
            if msg is None:
                continue
            d = decoder.decode(msg)
            if isinstance(d, TipPositionFrame):
                tips.append(d)
                counter = (counter + 1) & 0xF
                bus.send(to_can_message(build_current_command(
                    protocol, 0.5, enable=True, mode=AmplifierMode.CURRENT, counter=counter)))
            elif isinstance(d, AmplifierStatusFrame):
                statuses.append(d)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        bus.shutdown()
    assert proc.returncode == 0, err
    return json.loads(out), tips, statuses, decoder


def _check_session(report, tips, statuses, decoder):
    assert len(tips) > 100 and len(statuses) > 100
    assert decoder.counts.sum() == 0                         # every frame valid
    assert report["commands"] > 100                         # our replies crossed over
    enabled = [s for s in statuses if s.state == AmplifierState.ENABLED]
    assert enabled and enabled[-1].measured_current_A == pytest.approx(0.5)
    assert tips[-1].position_m > 5e-6                       # the tip rose under 0.5 A
    rec = read_truth(report["truth_log"])
    assert rec.size > 8 * 100 and rec["current_A"].max() == pytest.approx(0.5)


def test_serve_across_processes_over_python_can_remote(tmp_path, remote_server):
    _check_session(*_run_session(tmp_path, "remote", remote_server))


@pytest.mark.skipif(_socketcan_reason() is not None, reason=str(_socketcan_reason()))
def test_serve_across_processes_over_socketcan(tmp_path):
    _check_session(*_run_session(tmp_path, "socketcan", "vcan0"))
