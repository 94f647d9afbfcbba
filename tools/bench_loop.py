"""Benchmark of the realtime loop: lateness and overruns against a bare loop, recording and
rerun on/off, compute per cycle.

    python tools/bench_loop.py [--seconds 3] [--fifo] [--cpu N] [--json OUT]

The loop runs in realtime on a synthetic bus that hands it what the emulator sends (a valid
TipPosition every cycle, the AmplifierStatus at plant_sim.status_rate_hz; the position follows
the schedule) and swallows what it sends, so the figures are the loop's own: read + decode,
supervise, Kalman filter, limits, frame build + send, record. The baseline is a bare loop with
the same absolute-deadline sleep and busy-wait tail doing nothing, measured in the same run. A
further row busy-waits 70 % of the period (`loop.busy_wait_us`, as on a dedicated core:
nothing else runs on the loop's CPU between cycles, so its caches stay warm), and a last table
steps the loop back to back under a simulated clock (warm caches, no timing). Every row runs
with the daemon's realtime settings from `[loop]` (gc frozen and disabled; `--fifo` adds
SCHED_FIFO, to the bare loop and the rtctl loop alike), applied around each loop only, after
its recorder has started, as `rtctl run` does (the recorder stays an ordinary process). These
machines are shared VMs: compare the ratios, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.protocol import (
    AmplifierState,
    build_amplifier_status,
    build_tip_position,
    ids_from_can_config,
    load_protocol,
    next_counter,
    quantize_position_nm,
    to_can_message,
)
from rtctl.recording.record import LoopState
from rtctl.recording.recorder import RecorderConfig, RecorderHandle
from rtctl.runtime.busio import BusIO
from rtctl.runtime.clock import MonotonicClock, SimClock, wait_for_cycle
from rtctl.runtime.loop import ControlLoop
from rtctl.runtime.realtime import apply_realtime_settings, restore_gc


class SyntheticBus(can.BusABC):
    """Gives the loop what the emulator sends: a fresh sensor frame each cycle and the
    amplifier heartbeat every `status_every` cycles (plant_sim.status_rate_hz).

    Every frame is built before the clock starts (the peer's work is not the loop's): a
    command frame releases the next cycle's frames. The position follows the schedule's y*,
    so the loop runs its full RUNNING path with small innovations. FD sample times count up
    by one period."""

    @classmethod
    def for_config(cls, cfg, sched, cycles: int) -> SyntheticBus:
        """The bus for `cfg` (IDs, classic/FD, rate, status rate) and its schedule's y*."""
        protocol = load_protocol(ids_from_can_config(cfg.can), fd=cfg.can.fd)
        return cls(protocol, sched.y_star_m, cfg.can.fd, int(round(1e9 / cfg.loop.rate_hz)),
                   cycles, max(1, round(cfg.loop.rate_hz / cfg.plant_sim.status_rate_hz)))

    def __init__(self, protocol, y_star, fd: bool, period_ns: int, cycles: int,
                 status_every: int = 1):
        self.proto = protocol
        self.channel_info = "synthetic"
        self._frames: list[tuple[can.Message, ...]] = []
        tip_c = amp_c = 0
        for k in range(cycles + 2):
            nm, _ = quantize_position_nm(float(y_star[min(k, y_star.size - 1)]))
            st = (k * period_ns // 1000) & 0xFFFFFFFF if fd else None
            tip = build_tip_position(protocol, nm, valid=True, counter=tip_c, sample_time_us=st)
            amp = build_amplifier_status(protocol, 0.0, state=AmplifierState.ENABLED,
                                         fault_code=0, counter=amp_c)
            tip_c = next_counter(tip_c)
            if k % status_every == 0:
                amp_c = next_counter(amp_c)
                self._frames.append((to_can_message(tip), to_can_message(amp)))
            else:
                self._frames.append((to_can_message(tip),))
        self._next = 0
        self._pending: list = []
        super().__init__(channel="synthetic")
        self._release()

    def _release(self):
        frames = self._frames[min(self._next, len(self._frames) - 1)]
        self._pending = list(reversed(frames))      # popped from the end: tip first
        self._next += 1

    def _recv_internal(self, timeout):
        if self._pending:
            return self._pending.pop(), False
        return None, False

    def send(self, msg, timeout=None):
        if msg.arbitration_id == self.proto.ids.current_command_id:
            self._release()                 # next cycle's frames, as the plant would answer


class NullSink:
    def push(self, rec):
        return True

    def push_event(self, ev):
        return True


@contextlib.contextmanager
def realtime_section(rt):
    """The daemon's realtime settings around one loop only, as `rtctl run` applies them
    after starting its recorder: child processes started before (the recorder) stay
    ordinary processes instead of inheriting SCHED_FIFO. Yields the notes."""
    cpus = os.sched_getaffinity(0)
    notes = apply_realtime_settings(rt)
    try:
        yield notes
    finally:
        restore_gc(rt)
        os.sched_setaffinity(0, cpus)
        if rt.sched_fifo:
            try:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass


def bare_loop(rate_hz: float, seconds: float, busy_wait_ns: int, rt) -> dict:
    clock = MonotonicClock(busy_wait_ns)
    period = int(round(1e9 / rate_hz))
    n = int(seconds * rate_hz)
    late = np.empty(n, dtype=np.int64)
    t0 = clock.now_ns() + period
    k = i = 0
    overruns = 0
    with realtime_section(rt):
        t0 = clock.now_ns() + period
        while i < n:
            k, _, d, skipped = wait_for_cycle(clock, t0, k, period)
            overruns += int(skipped)
            late[i] = d
            i += 1
            k += 1
    return _summary(late, overruns, n, None)


def _summary(late_ns, overruns, cycles, compute_ns) -> dict:
    out = {"cycles": int(cycles), "overruns": int(overruns),
           "overrun_rate": overruns / max(cycles, 1),
           "lateness_p50_us": float(np.percentile(late_ns, 50)) / 1e3,
           "lateness_p99_us": float(np.percentile(late_ns, 99)) / 1e3}
    if compute_ns is not None:
        out["compute_p50_us"] = float(np.percentile(compute_ns, 50)) / 1e3
        out["compute_p99_us"] = float(np.percentile(compute_ns, 99)) / 1e3
    return out


class CollectSink:
    """Wraps a sink and keeps lateness, compute and state of every record."""

    def __init__(self, inner, n):
        self.inner, self.i = inner, 0
        self.late, self.comp = np.zeros(n, np.int64), np.zeros(n, np.int64)
        self.state = np.zeros(n, np.uint8)

    def push(self, rec):
        if self.i < self.late.size:
            self.late[self.i] = rec["lateness_ns"]
            self.comp[self.i] = rec["compute_ns"]
            self.state[self.i] = rec["state"]
            self.i += 1
        return self.inner.push(rec)

    def push_event(self, ev):
        return self.inner.push_event(ev)

    def alive(self):
        alive = getattr(self.inner, "alive", None)
        return True if alive is None else alive()


def rtctl_loop(cfg, sched, seconds: float, record: bool, tmp: Path, rt, rerun: str = "",
               busy_wait_ns: int | None = None) -> dict:
    n = int(seconds * cfg.loop.rate_hz)
    busio = BusIO(SyntheticBus.for_config(cfg, sched, n + 10), cfg.can)
    rec = None
    inner = NullSink()
    if record:
        rec = RecorderHandle(RecorderConfig(path=tmp / f"bench-{cfg.loop.rate_hz:.0f}.mcap",
                                            rerun=rerun))
        rec.start()
        inner = rec
    sink = CollectSink(inner, n)
    if busy_wait_ns is None:
        busy_wait_ns = int(cfg.loop.busy_wait_us * 1e3)
    loop = ControlLoop(cfg, sched, busio, MonotonicClock(busy_wait_ns), sink, autostart=True)
    try:
        with realtime_section(rt):
            loop.run(lambda: sink.i >= n)
    finally:
        if rec is not None:
            stats = rec.stop(10.0)
    out = _summary(sink.late[:sink.i], loop.counters.overruns, sink.i, sink.comp[:sink.i])
    out["final_state"] = loop.sup.state.name
    out["last_fault"] = loop.counters.last_fault
    out["running_fraction"] = float(np.mean(sink.state[:sink.i] == LoopState.RUNNING))
    if rec is not None:
        out["records_written"] = stats.cycles_written
        out["records_dropped"] = stats.cycles_dropped
    return out


#: Busy-wait share of the period in the "dedicated core" row: the loop hardly sleeps, so no
#: other task runs on its CPU between cycles (under SCHED_FIFO, below the kernel's 95 % RT
#: throttling limit).
SPIN_FRACTION = 0.7


def lockstep_compute(cfg, sched, cycles: int) -> dict:
    """The same loop and synthetic bus stepped back to back under a simulated clock: compute
    per cycle with warm caches (no sleep between cycles), the floor a spinning loop sees."""
    period = int(round(1e9 / cfg.loop.rate_hz))
    sink = CollectSink(NullSink(), cycles)
    loop = ControlLoop(cfg, sched, BusIO(SyntheticBus.for_config(cfg, sched, cycles + 10), cfg.can),
                       SimClock(), sink, autostart=True)
    for k in range(cycles):
        loop.cycle(k, k * period)
    comp = sink.comp[: sink.i]
    run = sink.state[: sink.i] == LoopState.RUNNING
    return {"cycles": int(sink.i), "running_fraction": float(run.mean()),
            "compute_p50_us": float(np.percentile(comp[run], 50)) / 1e3,
            "compute_p99_us": float(np.percentile(comp[run], 99)) / 1e3}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--fifo", action="store_true",
                    help="run every loop under SCHED_FIFO (needs root or CAP_SYS_NICE)")
    ap.add_argument("--cpu", type=int, default=-1,
                    help="pin every loop to this CPU (loop.cpu; the recorder stays unpinned)")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)
    rt = load_config(sets=[f"loop.sched_fifo={'true' if args.fifo else 'false'}",
                           f"loop.cpu={args.cpu}"]).loop
    with realtime_section(rt) as notes:       # what this machine grants, for the header
        pass
    results = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                           "python": sys.version.split()[0], "numpy": np.__version__},
               "date": time.strftime("%Y-%m-%d"), "command": " ".join(["python"] + sys.argv),
               "realtime": notes}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate, fd in ((2000.0, False), (5000.0, True)):
            # The synthetic peer answers each command, cycle by cycle, and cannot know which
            # deadlines the loop skipped: after an overrun its position lags the schedule and
            # its heartbeat the clock. Relax the innovation, heartbeat and overrun-streak
            # trips, or one VM stall would end the RUNNING path and the rest of the run would
            # time the cheaper FAULT path (the "cycles RUNNING" column shows it did not).
            sets = [f"loop.rate_hz={rate}", f"can.fd={'true' if fd else 'false'}",
                    f"reference.duration_s={max(args.seconds * 3, 1.0)}",
                    "safety.innovation_limit_m=1.0", "safety.max_overrun_streak=100000",
                    "safety.heartbeat_timeout_s=10.0"]
            cfg = load_config(sets=sets)
            sched = design_schedule(cfg)
            bare = bare_loop(rate, args.seconds, int(cfg.loop.busy_wait_us * 1e3), rt)
            off = rtctl_loop(cfg, sched, args.seconds, False, Path(tmp), rt)
            on = rtctl_loop(cfg, sched, args.seconds, True, Path(tmp), rt)
            viewer = f"save:{Path(tmp) / f'bench-{rate:.0f}.rrd'}"
            rr = rtctl_loop(cfg, sched, args.seconds, True, Path(tmp), rt, rerun=viewer)
            spin = rtctl_loop(cfg, sched, args.seconds, False, Path(tmp), rt,
                              busy_wait_ns=int(SPIN_FRACTION * 1e9 / rate))
            warm = lockstep_compute(cfg, sched, int(args.seconds * rate))
            results[f"{rate:.0f}"] = {"bare": bare, "record_off": off, "record_on": on,
                                      "record_rerun_on": rr, "spin": spin, "lockstep": warm}
            rows.append((rate, bare, off, on, rr, spin))
    print(render(rows, results))
    print()
    print("| rate | compute per cycle, lockstep back to back (warm caches) | p50 µs | p99 µs |")
    print("|---|---|---|---|")
    for rate, *_ in rows:
        w = results[f"{rate:.0f}"]["lockstep"]
        print(f"| {rate:.0f} Hz | {w['cycles']} cycles, {w['running_fraction']:.0%} RUNNING | "
              f"{w['compute_p50_us']:.1f} | {w['compute_p99_us']:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


def _ratio(a, b):
    return a / b if b > 0 else float("inf")


def render(rows, results) -> str:
    m = results["machine"]
    lines = [f"Machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}, numpy "
             f"{m['numpy']}; {results['date']}; `{results['command']}`; "
             f"{'; '.join(results['realtime'])}", "",
             "| rate | loop | lateness p50 µs | p99 µs | overrun rate | compute p50 µs | "
             "p99 µs | p50 ratio vs bare | p99 ratio vs bare | cycles RUNNING |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for rate, bare, off, on, rr, spin in rows:
        for name, r in (("bare busy-wait", bare), ("rtctl, recording off", off),
                        ("rtctl, recording on", on), ("rtctl, recording + rerun on", rr),
                        (f"rtctl, recording off, busy-wait {SPIN_FRACTION:.0%} of the period",
                         spin)):
            comp = (f"{r['compute_p50_us']:.1f} | {r['compute_p99_us']:.1f}"
                    if "compute_p50_us" in r else "– | –")
            running = f"{r['running_fraction']:.0%}" if "running_fraction" in r else "–"
            lines.append(
                f"| {rate:.0f} Hz | {name} | {r['lateness_p50_us']:.2f} | "
                f"{r['lateness_p99_us']:.1f} | {r['overrun_rate']:.4f} | {comp} | "
                f"{_ratio(r['lateness_p50_us'], bare['lateness_p50_us']):.2f} | "
                f"{_ratio(r['lateness_p99_us'], bare['lateness_p99_us']):.2f} | {running} |")
        for name, r in (("recording on / off", on), ("recording + rerun on / off", rr)):
            lines.append(f"| {rate:.0f} Hz | {name} | | | | | | "
                         f"{_ratio(r['lateness_p50_us'], off['lateness_p50_us']):.2f} | "
                         f"{_ratio(r['lateness_p99_us'], off['lateness_p99_us']):.2f} | |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
