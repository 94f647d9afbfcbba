"""Benchmark of the plant emulator (prints results; writes nothing).

Measured at 2 kHz, 16 elements, 8 substeps, with the truth `plant_sim.truth` names
(`--truth`; default the independent truth, 2·2¹⁶ hysterons; the design-model truth with
64 × 64 HEM points), on python-can's `virtual` bus, each figure over R repeats of the same
deterministic session:

1. physics: the truth's `step` alone, per control period, for both truths (same run; their
   ratio is printed);
2. emulator: publish + consume + advance per period inside a lockstep loop (frames encoded,
   sent, received and checked; a controller peer replies with one CurrentCommand); the
   lockstep loop also with the other truth, same run;
3. baselines, same run: the bare virtual bus carrying the same frames (each period a tip
   position out and a command back, the amplifier status out every `status_rate_hz` period;
   prebuilt, no codec), and its emulator-side share alone (the sends and the emulator's
   polls) — what any emulator pays python-can's `virtual` bus, which deep-copies every frame
   it carries; "emulator, own" is the emulator minus that share;
4. the lockstep loop total (emulator + peer) with and without the truth MCAP; the peer is a
   controller's hot path (pre-bound FrameEncoder, FrameDecoder.check, non-blocking poll);
5. realtime: `serve` at 5 kHz (CAN FD, truth log on: the ring and its writer process, as
   `plant-sim serve` runs it) for a few seconds against the same `serve` loop driving a node
   that does nothing (its bare skeleton: absolute deadlines, sleep + busy-wait tail, same
   run): missed cycles, lateness and work; and the truth writer's periods, drops, chunks, CPU share.

Two statistics per row: "best" = the fastest repeat's mean (what a run achieves), and
"floor" = the mean over periods of each period's fastest repeat (filters preemption on a
shared machine: the quiet-machine cost). Real-time factor = period / cost per period.
Goals: ≥ 10× in lockstep, 5 kHz in realtime.

    python tools/bench_plant_sim.py [--periods N] [--repeats R] [--realtime-s S]
                                    [--truth independent|design-model]
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import can
import numpy as np

from plant_sim.node import Emulator, protocol_from_config
from plant_sim.plant import AmpCommand
from plant_sim.server import StopFlag, serve
from plant_sim.truth_factory import TRUTHS, make_truth
from plant_sim.truth_writer import TruthWriter, TruthWriterConfig
from plant_sim.truthlog import TruthLog, truth_layout
from rtctl.config import config_to_toml, load_config
from rtctl.protocol import (
    AmplifierMode,
    FrameDecoder,
    FrameEncoder,
    MessageKind,
    nonblocking_poll,
)

SETS = ["loop.rate_hz=2000", "plant_sim.hysteresis_points=64"]
# All loops run with the garbage collector frozen and disabled, as `serve` does.
_TIP = int(MessageKind.TIP_POSITION)
_CURRENT = int(AmplifierMode.CURRENT)


def profile_A(n: int, rate_hz: float) -> np.ndarray:
    """A machining-like current: 100 Hz, 0.2..1.6 A."""
    t = np.arange(n) / rate_hz
    return 0.9 - 0.7 * np.cos(2 * np.pi * 100.0 * t)


def bench_physics(cfg, n: int) -> np.ndarray:
    """Seconds per period of the truth's `step`, one entry per period."""
    plant = make_truth(cfg)
    u = profile_A(n, cfg.loop.rate_hz).tolist()
    st = plant.rest_state()
    out = np.empty(n)
    pc = time.perf_counter
    for k, i in enumerate(u):
        cmd = AmpCommand(i, True, st.t_ns)
        a = pc()
        st, _ = plant.step(st, cmd, st.t_ns)
        out[k] = pc() - a
    return out


def bench_lockstep(cfg, n: int, channel: str, log_dir: Path | None) -> dict:
    """Lockstep loop; per-period seconds (arrays): emulator, total; the peer is the rest."""
    emu_bus = can.Bus(interface="virtual", channel=channel)
    ctl_bus = can.Bus(interface="virtual", channel=channel)
    log = None
    plant = make_truth(cfg)
    if log_dir is not None:
        log = TruthLog(log_dir / f"{channel}.mcap", plant, config_toml=config_to_toml(cfg))
    emu = Emulator(cfg, emu_bus, truth_log=log, plant=plant)
    protocol = protocol_from_config(cfg)
    check = FrameDecoder(protocol).check
    enc = FrameEncoder(protocol, MessageKind.CURRENT_COMMAND)
    poll, send = nonblocking_poll(ctl_bus), ctl_bus.send
    u = profile_A(n, cfg.loop.rate_hz).tolist()
    period, t, counter = emu.period_ns, 0, 0
    pc = time.perf_counter
    t_emu, t_all = np.empty(n), np.empty(n)
    for k, i in enumerate(u):
        a = pc()
        emu.publish(t)
        b = pc()
        while (msg := poll()) is not None:
            checked = check(msg)
            if checked is not None and checked[0] == _TIP:
                counter = (counter + 1) & 0xF
                send(enc.message(enc.payload((counter, 1, _CURRENT, round(i * 1e6), 0, 0))))
        c = pc()
        emu.consume(t)
        emu.advance(t, period)
        d = pc()
        t_emu[k], t_all[k] = (b - a) + (d - c), d - a
        t += period
    a = pc()
    emu.close()          # writes the remaining truth records: charged to the last period
    t_all[-1] += pc() - a
    emu_bus.shutdown()
    ctl_bus.shutdown()
    return {"emulator": t_emu, "total": t_all}


def bench_bus(n: int, channel: str, status_every: int) -> dict:
    """Bare virtual bus, the emulator's frames (tip out and command back each period, status
    out every `status_every`), prebuilt, no codec, polled as the emulator and the peer poll.
    Per-period seconds: all, emulator side."""
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    tip = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False)
    status = can.Message(arbitration_id=0x130, data=bytes(8), is_extended_id=False)
    cmd = can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=False)
    poll_a, poll_b = nonblocking_poll(a), nonblocking_poll(b)
    pc = time.perf_counter
    t_all, t_emu = np.empty(n), np.empty(n)
    for k in range(n):
        s = pc()
        a.send(tip)
        if k % status_every == 0:
            a.send(status)
        m = pc()
        while poll_b() is not None:
            pass
        b.send(cmd)
        r = pc()
        while poll_a() is not None:
            pass
        e = pc()
        t_all[k], t_emu[k] = e - s, (m - s) + (e - r)
    a.shutdown()
    b.shutdown()
    return {"total": t_all, "emulator": t_emu}


class _IdleNode:
    """What `serve` drives, doing nothing: the bare loop skeleton of the realtime baseline."""

    def __init__(self, period_ns: int, t0_ns: int) -> None:
        self.period_ns = period_ns
        self.sync = False                       # free-running (no SYNC mode)
        self.state = SimpleNamespace(t_ns=t0_ns)
        self.truth_log = None
        self.stats = SimpleNamespace(commands=0)
        self.decoder = SimpleNamespace(counts=np.zeros(1, dtype=np.int64))

    def publish(self, t_ns: int) -> None:
        pass

    def consume(self, t_ns: int) -> None:
        pass

    def advance(self, t_ns: int, period_ns: int) -> None:
        pass


def bench_realtime(seconds: float, bare: bool, truth: str) -> dict:
    """`serve` at 5 kHz (CAN FD) with the truth writer process, or (bare) with a node doing
    nothing. With the truth log, "truth" holds the writer's final `TruthWriterStats`."""
    cfg = load_config(None, ["loop.rate_hz=5000", "can.fd=true",
                             "plant_sim.hysteresis_points=64", f"plant_sim.truth={truth}"])
    plant = make_truth(cfg)
    busy = cfg.loop.busy_wait_us
    if bare:
        t0 = time.monotonic_ns() + 10 * plant.period_ns
        return serve(_IdleNode(plant.period_ns, t0), busy_wait_us=busy, stop=StopFlag(),
                     duration_s=seconds).as_dict()
    bus = can.Bus(interface="virtual", channel="bench_rt", fd=True)
    peer = can.Bus(interface="virtual", channel="bench_rt", fd=True)   # frames go somewhere
    with tempfile.TemporaryDirectory() as d:
        writer = TruthWriter(TruthWriterConfig(path=Path(d) / "rt.mcap",
                                               layout=truth_layout(plant),
                                               config_toml=config_to_toml(cfg)))
        writer.start()
        try:
            t0 = time.monotonic_ns() + 10 * plant.period_ns
            emu = Emulator(cfg, bus, t0_ns=t0, truth_log=writer.sink, plant=plant)
            cpu0 = _cpu_ns(writer.pid)
            rep = serve(emu, busy_wait_us=busy, stop=StopFlag(), duration_s=seconds,
                        truth=writer).as_dict()
            rep["truth_cpu_share"] = (_cpu_ns(writer.pid) - cpu0) * 1e-9 / seconds
        finally:
            rep_truth = writer.stop()
    bus.shutdown()
    peer.shutdown()
    rep["truth"] = rep_truth
    return rep


def _cpu_ns(pid: int) -> int:
    """CPU time of a process so far [ns] (Linux /proc/<pid>/schedstat)."""
    return int(Path(f"/proc/{pid}/schedstat").read_text().split()[0])


def stats(runs: list[np.ndarray]) -> tuple[float, float]:
    """(best: the fastest repeat's mean, floor: mean of each period's fastest repeat), s."""
    return min(float(r.mean()) for r in runs), float(np.min(runs, axis=0).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--realtime-s", type=float, default=3.0)
    ap.add_argument("--truth", choices=TRUTHS, default="independent",
                    help="the truth of the emulator rows (physics rows: both)")
    args = ap.parse_args()
    cfg = load_config(None, [*SETS, f"plant_sim.truth={args.truth}"])
    other = load_config(None, [*SETS, "plant_sim.truth="
                               + next(t for t in TRUTHS if t != args.truth)])
    period_s = cfg.dt_s
    gc.collect()
    gc.freeze()          # as the realtime loops do (loop.gc_freeze): no collection in loops
    gc.disable()
    n, R = args.periods, args.repeats
    bench_physics(cfg, 200)                                     # warm-up
    phys = [bench_physics(cfg, n) for _ in range(R)]
    bench_physics(other, 200)
    phys_other = [bench_physics(other, n) for _ in range(R)]
    status_every = max(1, round(cfg.loop.rate_hz / cfg.plant_sim.status_rate_hz))
    bus = [bench_bus(n, f"bench_bus_{r}", status_every) for r in range(R)]
    runs = [bench_lockstep(cfg, n, f"bench_ls_{r}", None) for r in range(R)]
    runs_other = [bench_lockstep(other, n, f"bench_lso_{r}", None) for r in range(R)]
    with tempfile.TemporaryDirectory() as d:
        logged = [bench_lockstep(cfg, n, f"bench_log_{r}", Path(d)) for r in range(R)]
    rows = {
        f"physics  {args.truth} truth step": stats(phys),
        f"physics  {other.plant_sim.truth} truth step": stats(phys_other),
        "baseline bare virtual bus, same frames": stats([b["total"] for b in bus]),
        "baseline  its emulator side (sends, polls)": stats([b["emulator"] for b in bus]),
        "emulator publish+consume+advance": stats([r["emulator"] for r in runs]),
        "emulator  own (minus its bus side)": (0.0, 0.0),
        "lockstep loop (emulator + peer)": stats([r["total"] for r in runs]),
        f"lockstep loop, {other.plant_sim.truth} truth": stats([r["total"] for r in runs_other]),
        "lockstep loop + truth MCAP": stats([r["total"] for r in logged]),
        "  emulator with truth MCAP": stats([r["emulator"] for r in logged]),
    }
    emu = rows["emulator publish+consume+advance"]
    side = rows["baseline  its emulator side (sends, polls)"]
    rows["emulator  own (minus its bus side)"] = (emu[0] - side[0], emu[1] - side[1])
    us = 1e6
    print(f"plant_sim benchmark: {cfg.loop.rate_hz:g} Hz (period {period_s * us:.0f} us), "
          f"{args.truth} truth (design model: 64x64 HEM points), 16 elements, 8 substeps, "
          f"virtual bus; {R} repeats x {n} periods")
    print(f"  machine: {platform.platform()}, {os.cpu_count()} CPUs, Python "
          f"{sys.version.split()[0]}, numpy {np.__version__}, python-can {can.__version__}; "
          f"{time.strftime('%Y-%m-%d')}")
    print(f"  {'':45s} {'best us':>8s} {'RTF':>6s} {'floor us':>9s} {'RTF':>6s}")
    for label, (best, floor) in rows.items():
        print(f"  {label:45s} {best * us:8.1f} {period_s / best:5.1f}x "
              f"{floor * us:9.1f} {period_s / floor:5.1f}x")
    ind = rows["physics  independent truth step"]
    des = rows["physics  design-model truth step"]
    print(f"  physics independent / design-model truth: best {ind[0] / des[0]:.2f}, "
          f"floor {ind[1] / des[1]:.2f}")
    base = rows["baseline bare virtual bus, same frames"]
    print(f"  emulator / bare virtual bus: best {emu[0] / base[0]:.2f}, "
          f"floor {emu[1] / base[1]:.2f}")
    if args.realtime_s > 0:
        for name, bare in (("bare serve loop", True), ("realtime serve 5 kHz", False)):
            rt = bench_realtime(args.realtime_s, bare, args.truth)
            total = rt["cycles"] + rt["missed"]
            print(f"  {name:21s} {args.realtime_s:g} s: {total} periods, {rt['missed']} "
                  f"missed ({rt['missed'] / max(total, 1):.2%}), lateness median "
                  f"{rt['lateness_median_us']:.1f} us, max {rt['lateness_max_us']:.0f} us, "
                  f"{rt['late_over_100us']} > 100 us late; work median "
                  f"{rt['work_median_us']:.1f} us, max {rt['work_max_us']:.0f} us "
                  f"(period 200 us{', FD, truth log' if not bare else ''})")
            if not bare:
                tw = rt["truth"]
                print(f"  {'  truth writer process':21s} {tw.periods_written} periods written, "
                      f"{tw.periods_dropped} dropped, {tw.chunks} chunks, longest chunk write "
                      f"{tw.max_chunk_write_ms:.1f} ms, CPU {rt['truth_cpu_share']:.1%} of a "
                      f"core, complete: {tw.complete}"
                      f"{', ' + tw.error_text if tw.error_text else ''}")


if __name__ == "__main__":
    main()
