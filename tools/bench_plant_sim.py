"""Benchmark of the plant emulator (prints results; writes nothing).

Measured at 2 kHz with 64 × 64 HEM points, 16 elements, 8 substeps, on python-can's
`virtual` bus, each figure the best of several repeats (shared 2-core VMs are noisy):

1. physics: `TruthPlant.step` alone, per control period;
2. emulator: publish + consume + advance per period inside a lockstep loop (frames built,
   sent, received and decoded; a controller peer replies with one CurrentCommand);
3. baseline: a bare loop sending and receiving the same three frames per period (prebuilt
   messages, no building or decoding) — the bus cost any emulator pays;
4. lockstep loop total (emulator + peer) with and without the truth MCAP;
5. realtime: `serve` at 5 kHz (CAN FD) for a few seconds: missed cycles and lateness.

Real-time factor = period / cost per period. Goal: ≥ 10× in lockstep, 5 kHz in realtime.

    python tools/bench_plant_sim.py [--periods N] [--repeats R] [--realtime-s S]
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import time
from pathlib import Path

import can
import numpy as np

from plant_sim.node import Emulator, protocol_from_config
from plant_sim.params import truth_parameters
from plant_sim.plant import AmpCommand, TruthPlant
from plant_sim.server import StopFlag, serve
from plant_sim.truthlog import TruthLog
from rtctl.config import config_to_toml, load_config
from rtctl.protocol import (
    AmplifierMode,
    FrameDecoder,
    TipPositionFrame,
    build_current_command,
    to_can_message,
)

SETS = ["loop.rate_hz=2000", "plant_sim.hysteresis_points=64"]
# All loops run with the garbage collector frozen and disabled, as `serve` does.


def profile_A(n: int, rate_hz: float) -> np.ndarray:
    """A machining-like current: 100 Hz, 0.2..1.6 A."""
    t = np.arange(n) / rate_hz
    return 0.9 - 0.7 * np.cos(2 * np.pi * 100.0 * t)


def bench_physics(cfg, n: int) -> float:
    plant = TruthPlant(truth_parameters(cfg))
    u = profile_A(n, cfg.loop.rate_hz).tolist()
    st = plant.rest_state()
    t0 = time.perf_counter()
    for i in u:
        st, _ = plant.step(st, AmpCommand(i, True, st.t_ns), st.t_ns)
    return (time.perf_counter() - t0) / n


def bench_lockstep(cfg, n: int, channel: str, log_dir: Path | None) -> dict:
    """Lockstep loop; returns per-period seconds: emulator, peer, total."""
    emu_bus = can.Bus(interface="virtual", channel=channel)
    ctl_bus = can.Bus(interface="virtual", channel=channel)
    log = None
    plant = TruthPlant(truth_parameters(cfg))
    if log_dir is not None:
        log = TruthLog(log_dir / f"{channel}.mcap", plant, config_toml=config_to_toml(cfg))
    emu = Emulator(cfg, emu_bus, truth_log=log, plant=plant)
    protocol = protocol_from_config(cfg)
    dec = FrameDecoder(protocol)
    u = profile_A(n, cfg.loop.rate_hz).tolist()
    period, t, counter = emu.period_ns, 0, 0
    pc = time.perf_counter
    t_emu = 0.0
    t_start = pc()
    for i in u:
        a = pc()
        emu.publish(t)
        b = pc()
        while (msg := ctl_bus.recv(0.0)) is not None:
            if isinstance(dec.decode(msg), TipPositionFrame):
                counter = (counter + 1) & 0xF
                ctl_bus.send(to_can_message(build_current_command(
                    protocol, i, enable=True, mode=AmplifierMode.CURRENT, counter=counter)))
        c = pc()
        emu.consume(t)
        emu.advance(t, period)
        t_emu += (b - a) + (pc() - c)
        t += period
    emu.close()          # includes writing the remaining truth records
    total = pc() - t_start
    emu_bus.shutdown()
    ctl_bus.shutdown()
    return {"emulator": t_emu / n, "total": total / n, "peer": (total - t_emu) / n}


def bench_baseline(n: int, channel: str) -> float:
    """Bare loop: the same 3 frames a period (2 out, 1 back), prebuilt, no codec."""
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    tip = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False)
    status = can.Message(arbitration_id=0x130, data=bytes(8), is_extended_id=False)
    cmd = can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=False)
    t0 = time.perf_counter()
    for _ in range(n):
        a.send(tip)
        a.send(status)
        while b.recv(0.0) is not None:
            pass
        b.send(cmd)
        while a.recv(0.0) is not None:
            pass
    dt = (time.perf_counter() - t0) / n
    a.shutdown()
    b.shutdown()
    return dt


def bench_realtime(seconds: float) -> dict:
    cfg = load_config(None, ["loop.rate_hz=5000", "can.fd=true",
                             "plant_sim.hysteresis_points=64"])
    bus = can.Bus(interface="virtual", channel="bench_rt", fd=True)
    peer = can.Bus(interface="virtual", channel="bench_rt", fd=True)   # frames go somewhere
    plant = TruthPlant(truth_parameters(cfg))
    with tempfile.TemporaryDirectory() as d:
        log = TruthLog(Path(d) / "rt.mcap", plant, config_toml=config_to_toml(cfg),
                       batch_periods=1 << 30)
        emu = Emulator(cfg, bus, t0_ns=time.monotonic_ns() + 10 * plant.period_ns,
                       truth_log=log, plant=plant)
        rep = serve(emu, busy_wait_us=cfg.loop.busy_wait_us, stop=StopFlag(),
                    duration_s=seconds, log_batch=8)
        log.close()
    bus.shutdown()
    peer.shutdown()
    return rep.as_dict()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--realtime-s", type=float, default=3.0)
    args = ap.parse_args()
    cfg = load_config(None, SETS)
    period_s = cfg.dt_s
    gc.collect()
    gc.freeze()          # as the realtime loops do (loop.gc_freeze): no collection in loops
    gc.disable()
    n, R = args.periods, args.repeats
    bench_physics(cfg, 200)                                     # warm-up
    phys = min(bench_physics(cfg, n) for _ in range(R))
    base = min(bench_baseline(n, f"bench_base_{r}") for r in range(R))
    runs = [bench_lockstep(cfg, n, f"bench_ls_{r}", None) for r in range(R)]
    with tempfile.TemporaryDirectory() as d:
        logged = [bench_lockstep(cfg, n, f"bench_log_{r}", Path(d)) for r in range(R)]
    best = min(runs, key=lambda r: r["total"])
    best_log = min(logged, key=lambda r: r["total"])
    us = 1e6
    print(f"plant_sim benchmark: {cfg.loop.rate_hz:g} Hz (period {period_s * us:.0f} us), "
          f"64x64 HEM points, 16 elements, 8 substeps, virtual bus; best of {R} x {n} periods")
    print(f"  physics  TruthPlant.step             {phys * us:7.1f} us/period  "
          f"RTF {period_s / phys:6.1f}x")
    print(f"  baseline bare CAN loop (3 frames)    {base * us:7.1f} us/period  "
          f"RTF {period_s / base:6.1f}x")
    print(f"  emulator publish+consume+advance     {best['emulator'] * us:7.1f} us/period  "
          f"RTF {period_s / best['emulator']:6.1f}x  "
          f"({best['emulator'] / base:.2f}x the bare CAN loop)")
    print(f"  lockstep loop (emulator + peer)      {best['total'] * us:7.1f} us/period  "
          f"RTF {period_s / best['total']:6.1f}x  (peer {best['peer'] * us:.1f} us)")
    print(f"  lockstep loop + truth MCAP           {best_log['total'] * us:7.1f} us/period  "
          f"RTF {period_s / best_log['total']:6.1f}x  "
          f"(emulator {best_log['emulator'] * us:.1f} us)")
    if args.realtime_s > 0:
        rt = bench_realtime(args.realtime_s)
        print(f"  realtime serve 5 kHz (FD, truth log) {args.realtime_s:.0f} s: "
              f"{rt['cycles']} cycles, {rt['missed']} missed, lateness median "
              f"{rt['lateness_median_us']:.1f} us, max {rt['lateness_max_us']:.0f} us, "
              f"{rt['late_over_100us']} cycles > 100 us late; work per cycle median "
              f"{rt['work_median_us']:.1f} us, max {rt['work_max_us']:.0f} us (period 200 us)")


if __name__ == "__main__":
    main()
