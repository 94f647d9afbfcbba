"""Benchmark of the realtime loop: lateness and overruns against a bare loop, recording and
rerun on/off, compute per cycle and sensor-to-command latency.

    python tools/bench_loop.py [--seconds 3] [--rounds 6] [--fifo] [--mlockall] [--cpu N]
                               [--json OUT]

The loop runs in realtime on a synthetic bus that hands it what the emulator sends (a valid
TipPosition every cycle, the AmplifierStatus at plant_sim.status_rate_hz; the position follows
the schedule) and swallows what it sends, so the figures are the loop's own: read + decode,
supervise, Kalman filter, limits, frame build + send, record. The bus also times each cycle's
first poll to its command frame: the sensor-to-command latency inside the cycle.

The baseline is a bare loop with the same absolute-deadline sleep and busy-wait tail doing
nothing. Every variant runs `--rounds` times for `--seconds / --rounds` each, interleaved in
rounds whose order rotates, so that the host's noise (these are shared VMs) falls on all of
them alike; a second bare loop in every round ("bare, again") shows what that noise alone
does to a ratio. Tables give the pooled figures and, per round, the p99 ratio to that round's
bare loop (median and range). A further variant busy-waits 70 % of the period
(`loop.busy_wait_us`, as on a dedicated core: nothing else runs on the loop's CPU between
cycles), and a last table steps the loop back to back under a simulated clock (warm caches,
no timing). Every block runs with the daemon's realtime settings from `[loop]` (gc frozen and
disabled; `--fifo` adds SCHED_FIFO, to the bare loop and the rtctl loop alike), applied
around the loop only, after its recorder has started, as `rtctl run` does (the recorder stays
an ordinary process). Compare the ratios, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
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
from rtctl.host.realtime import apply_realtime_settings, restore_gc
from rtctl.learning import learner_for
from rtctl.protocol import (
    SPINDLE_REVOLUTION_MODULUS,
    AmplifierState,
    build_amplifier_status,
    build_spindle_angle,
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


class SyntheticBus(can.BusABC):
    """Gives the loop what the emulator sends: a fresh sensor frame each cycle and the
    amplifier heartbeat every `status_every` cycles (plant_sim.status_rate_hz).

    Every frame is built before the clock starts (the peer's work is not the loop's): a
    command frame releases the next cycle's frames. The position follows the schedule's y*,
    so the loop runs its full RUNNING path with small innovations. The sample stamps (FD
    sample_time_us, classic sample_tag) count up by one period: a frame whose stamp does not
    move is not a new sample to the loop."""

    @classmethod
    def for_config(cls, cfg, sched, cycles: int, y_star=None,
                   encoder: bool = False) -> SyntheticBus:
        """The bus for `cfg` (IDs, classic/FD, rate, status rate) and its schedule's y* (an
        orbit schedule has none: pass the time schedule's). Under angle sync, or with
        `encoder`, the samples carry the encoder of a spindle at reference.rpm (FD: in
        TipPosition_FD; classic: a SpindleAngle frame after each TipPosition)."""
        protocol = load_protocol(ids_from_can_config(cfg.can), fd=cfg.can.fd)
        ref = cfg.reference
        spindle = ((ref.encoder_counts, ref.rpm, SPINDLE_REVOLUTION_MODULUS[bool(cfg.can.fd)])
                   if ref.by_angle or encoder else None)
        return cls(protocol, sched.y_star_m if y_star is None else y_star, cfg.can.fd,
                   int(round(1e9 / cfg.loop.rate_hz)), cycles,
                   max(1, round(cfg.loop.rate_hz / cfg.plant_sim.status_rate_hz)), spindle)

    def __init__(self, protocol, y_star, fd: bool, period_ns: int, cycles: int,
                 status_every: int = 1, spindle: tuple[int, float, int] | None = None):
        self.proto = protocol
        self.channel_info = "synthetic"
        self._frames: list[tuple[can.Message, ...]] = []
        tip_c = amp_c = 0
        ang_c = 0
        for k in range(cycles + 2):
            nm, _ = quantize_position_nm(float(y_star[min(k, y_star.size - 1)]))
            t_us = k * period_ns // 1000
            st = t_us & 0xFFFFFFFF if fd else None
            enc = {}
            if spindle is not None:                 # the encoder latched at the sample
                n_counts, rpm, wrap = spindle
                turns = rpm / 60.0 * k * period_ns * 1e-9
                enc = {"encoder_count": int((turns % 1.0) * n_counts),
                       "spindle_revolution": int(turns) % wrap}
            tip = build_tip_position(protocol, nm, valid=True, counter=tip_c, sample_time_us=st,
                                     sample_tag=0 if fd else t_us & 0xFFFF,
                                     **(enc if fd else {}))
            frames = [to_can_message(tip)]
            if enc and not fd:
                frames.append(to_can_message(build_spindle_angle(
                    protocol, enc["encoder_count"], spindle_revolution=enc["spindle_revolution"],
                    sample_tag=t_us & 0xFFFF, counter=ang_c)))
                ang_c = next_counter(ang_c)
            tip_c = next_counter(tip_c)
            if k % status_every == 0:
                amp = build_amplifier_status(protocol, 0.0, state=AmplifierState.ENABLED,
                                             fault_code=0, counter=amp_c)
                amp_c = next_counter(amp_c)
                frames.append(to_can_message(amp))
            self._frames.append(tuple(frames))
        self._next = 0
        self._pending: tuple = ()
        self._i = 0
        self._command_id = protocol.ids.current_command_id
        self.io_ns = np.zeros(cycles, dtype=np.int64)
        self._sent = 0
        self._t_read = 0
        super().__init__(channel="synthetic")
        self._release()

    def _release(self):
        self._pending = self._frames[min(self._next, len(self._frames) - 1)]   # tip first
        self._i = 0
        self._next += 1

    def _recv_internal(self, timeout):
        i = self._i
        if i < len(self._pending):
            if i == 0:
                self._t_read = time.perf_counter_ns()    # the cycle's first poll
            self._i = i + 1
            return self._pending[i], False
        return None, False

    def send(self, msg, timeout=None):
        if msg.arbitration_id == self._command_id:
            n = self._sent
            if n < self.io_ns.size:     # sensor to command: first poll → command frame
                self.io_ns[n] = time.perf_counter_ns() - self._t_read
                self._sent = n + 1
            self._release()             # next cycle's frames, as the plant would answer

    def shutdown(self):
        self._frames = []
        super().shutdown()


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
    """The baseline block: the loop's timing skeleton (same sleep, tail and skip rule)."""
    clock = MonotonicClock(busy_wait_ns)
    period = int(round(1e9 / rate_hz))
    n = int(seconds * rate_hz)
    late = np.empty(n, dtype=np.int64)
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
    return {"late": late, "overruns": overruns}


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
    """One block of the realtime loop on the synthetic bus (its recorder started first)."""
    n = int(seconds * cfg.loop.rate_hz)
    bus = SyntheticBus.for_config(cfg, sched, n + 10)
    busio = BusIO(bus, cfg.can)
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
        bus.shutdown()
        if rec is not None:
            stats = rec.stop(10.0)
    out = {"late": sink.late[:sink.i], "compute": sink.comp[:sink.i],
           "running": sink.state[:sink.i] == LoopState.RUNNING,
           "io": bus.io_ns[:bus._sent], "overruns": loop.counters.overruns,
           "final_state": loop.sup.state.name, "last_fault": loop.counters.last_fault}
    if rec is not None:
        out["records_written"] = stats.cycles_written
        out["records_dropped"] = stats.cycles_dropped
    return out


#: Busy-wait share of the period in the "dedicated core" row: the loop hardly sleeps, so no
#: other task runs on its CPU between cycles (under SCHED_FIFO, below the kernel's 95 % RT
#: throttling limit).
SPIN_FRACTION = 0.7

#: The variants of a round, in table order. "bare, again" is the baseline measured a second
#: time in the same round: its ratio to "bare" is what the host's noise alone gives.
VARIANTS = (("bare", "bare busy-wait"), ("bare_again", "bare busy-wait, again"),
            ("record_off", "rtctl, recording off"), ("record_on", "rtctl, recording on"),
            ("record_rerun_on", "rtctl, recording + rerun on"),
            ("spin", f"rtctl, recording off, busy-wait {SPIN_FRACTION:.0%} of the period"))


def run_block(name: str, cfg, sched, seconds: float, tmp: Path, rt) -> dict:
    rate = cfg.loop.rate_hz
    if name.startswith("bare"):
        return bare_loop(rate, seconds, int(cfg.loop.busy_wait_us * 1e3), rt)
    if name == "spin":
        return rtctl_loop(cfg, sched, seconds, False, tmp, rt,
                          busy_wait_ns=int(SPIN_FRACTION * 1e9 / rate))
    rerun = f"save:{tmp / f'bench-{rate:.0f}.rrd'}" if name == "record_rerun_on" else ""
    return rtctl_loop(cfg, sched, seconds, name != "record_off", tmp, rt, rerun=rerun)


def interleaved(cfg, sched, seconds: float, rounds: int, tmp: Path, rt) -> dict:
    """Every variant `rounds` times, a block of seconds / rounds each, in rounds that rotate
    their order: host noise (other VMs, other tasks) then falls on every variant alike
    instead of on whichever ran during a noisy second. Returns per variant its blocks."""
    blocks: dict[str, list[dict]] = {name: [] for name, _ in VARIANTS}
    names = [name for name, _ in VARIANTS]
    for r in range(rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for name in order:
            blocks[name].append(run_block(name, cfg, sched, seconds / rounds, tmp, rt))
        print(f"  {cfg.loop.rate_hz:.0f} Hz: round {r + 1}/{rounds} done", file=sys.stderr)
    return blocks


def _p(a, q) -> float:
    return float(np.percentile(a, q)) / 1e3 if len(a) else float("nan")


def summarize(blocks: list[dict], bare: list[dict]) -> dict:
    """Pooled figures of a variant's blocks, and its per-round p99 ratio to the bare loop."""
    late = np.concatenate([b["late"] for b in blocks])
    cycles = late.size
    overruns = sum(b["overruns"] for b in blocks)
    out = {"cycles": int(cycles), "overruns": int(overruns),
           "overrun_rate": overruns / max(cycles + overruns, 1),
           "lateness_p50_us": _p(late, 50), "lateness_p99_us": _p(late, 99),
           "round_p99_ratio": [_p(b["late"], 99) / max(_p(a["late"], 99), 1e-9)
                               for b, a in zip(blocks, bare, strict=True)]}
    if "compute" in blocks[0]:
        comp = np.concatenate([b["compute"][b["running"]] for b in blocks])
        io = np.concatenate([b["io"] for b in blocks])
        out.update(compute_p50_us=_p(comp, 50), compute_p99_us=_p(comp, 99),
                   io_p50_us=_p(io, 50), io_p99_us=_p(io, 99),
                   running_fraction=float(np.mean(np.concatenate(
                       [b["running"] for b in blocks]))),
                   final_states=sorted({b["final_state"] for b in blocks}),
                   records_dropped=int(sum(b.get("records_dropped", 0) for b in blocks)))
    return out


def lockstep_compute(cfg, sched, cycles: int, y_star=None, learning=None,
                     compiled: bool = True, encoder: bool = False) -> dict:
    """The same loop and synthetic bus stepped back to back under a simulated clock: compute
    per cycle with warm caches (no sleep between cycles), the floor a spinning loop sees.
    `compiled`: the angle path on the compiled core (when built) or its Python twin;
    `encoder`: the bus carries the spindle's encoder also under time sync."""
    period = int(round(1e9 / cfg.loop.rate_hz))
    sink = CollectSink(NullSink(), cycles)
    bus = SyntheticBus.for_config(cfg, sched, cycles + 10, y_star, encoder)
    loop = ControlLoop(cfg, sched, BusIO(bus, cfg.can), SimClock(), sink, autostart=True,
                       controller="nonlinear-lqg-learning" if learning else "nonlinear-lqg",
                       learning=learning, compiled_core=compiled)
    for k in range(cycles):
        loop.cycle(k, k * period)
    bus.shutdown()
    comp = sink.comp[: sink.i]
    run = sink.state[: sink.i] == LoopState.RUNNING
    io = bus.io_ns[: bus._sent]
    return {"cycles": int(sink.i), "running_fraction": float(run.mean()),
            "compute_p50_us": _p(comp[run], 50), "compute_p99_us": _p(comp[run], 99),
            "compute_mean_us": float(np.mean(comp[run])) / 1e3 if run.any() else math.nan,
            "io_p50_us": _p(io, 50)}


#: The warm-cycle variants of the angle path's table: (name, reference.sync, learning, the
#: angle path on the compiled core: `rtctl.runtime.compiled`; "python" its Python twin). The
#: "encoder" variant is the time path receiving the encoder as the angle path does (classic:
#: the SpindleAngle frame, read and checked, then unused; FD: the same frames as "time").
ANGLE_VARIANTS = (("time", "time", False, True), ("time_encoder", "time", False, True),
                  ("time_learning", "time", True, True),
                  ("angle", "angle", False, True), ("angle_learning", "angle", True, True),
                  ("angle_python", "angle", False, False),
                  ("angle_learning_python", "angle", True, False))
#: What each angle variant's added cost is measured against (the same run's rounds): the
#: time path without learning, the time path with the same bus traffic (what the lookup and
#: the learner add beyond the encoder's frame), and for the per-revolution learner also the
#: per-lobe one.
ANGLE_BASELINES = {"time_encoder": ("time",), "time_learning": ("time",),
                   "angle": ("time", "time_encoder"),
                   "angle_learning": ("time", "time_encoder", "time_learning"),
                   "angle_python": ("time", "time_encoder"),
                   "angle_learning_python": ("time", "time_encoder", "time_learning")}


def angle_path(sets: list[str], time_sched, cycles: int, rounds: int) -> dict:
    """Warm cycles (`lockstep_compute`) by time (also with the encoder's frames on the bus),
    by time with the per-lobe learner, by angle and by angle with the per-revolution learner
    (on the compiled core and on its Python twin), interleaved over `rounds`: per round the
    compute p50 and mean, and what each adds to its baselines' warm cycle (`ANGLE_BASELINES`;
    the median over rounds of the same round's difference). Learning by time needs a lobe
    period of whole cycles: at 2 and 5 kHz and the default 3000 rpm × 2 lobes it has one."""
    runs, designed = {}, {}
    for name, sync, learn, comp in ANGLE_VARIANTS:
        cfg = load_config(sets=[*sets, f'reference.sync="{sync}"',
                                *(["learning.enabled=true"] if learn else [])])
        if sync == "time":
            sched = time_sched
        elif learn in designed:                 # the Python variants play the same design
            sched = designed[learn]
        else:
            sched = designed[learn] = design_schedule(cfg)
        runs[name] = (cfg, sched, learn, comp)
    out = {name: {"p50_us": [], "mean_us": [], "running_fraction": []}
           for name, *_ in ANGLE_VARIANTS}
    for r in range(rounds):
        order = [v[0] for v in ANGLE_VARIANTS]
        order = order[r % len(order):] + order[:r % len(order)]
        for name in order:
            cfg, sched, learn, comp = runs[name]    # a fresh learner every round
            learning = (learner_for(cfg, sched, "nonlinear-lqg-learning", compiled=comp)
                        if learn else None)
            w = lockstep_compute(cfg, sched, cycles, time_sched.y_star_m, learning, comp,
                                 encoder=name == "time_encoder")
            out[name]["p50_us"].append(w["compute_p50_us"])
            out[name]["mean_us"].append(w["compute_mean_us"])
            out[name]["running_fraction"].append(w["running_fraction"])
    for name, bases in ANGLE_BASELINES.items():
        out[name]["added"] = {
            base: {"p50_us": float(np.median(np.subtract(out[name]["p50_us"],
                                                         out[base]["p50_us"]))),
                   "mean_us": float(np.median(np.subtract(out[name]["mean_us"],
                                                          out[base]["mean_us"])))}
            for base in bases}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0,
                    help="seconds of each variant per rate, over all its rounds (default 3)")
    ap.add_argument("--rounds", type=int, default=6,
                    help="interleaved rounds the seconds are split into (default 6)")
    ap.add_argument("--fifo", action="store_true",
                    help="run every loop under SCHED_FIFO (needs root or CAP_SYS_NICE)")
    ap.add_argument("--mlockall", action="store_true",
                    help="lock the benchmark's memory (loop.mlockall; kept for the whole run)")
    ap.add_argument("--cpu", type=int, default=-1,
                    help="pin every loop to this CPU (loop.cpu; the recorder stays unpinned)")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.seconds <= 0:
        ap.error("--rounds must be ≥ 1 and --seconds > 0")
    rt = load_config(sets=[f"loop.sched_fifo={'true' if args.fifo else 'false'}",
                           f"loop.cpu={args.cpu}",
                           f"loop.mlockall={'true' if args.mlockall else 'false'}"]).loop
    with realtime_section(rt) as notes:       # what this machine grants, for the header
        pass
    results = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                           "python": sys.version.split()[0], "numpy": np.__version__},
               "date": time.strftime("%Y-%m-%d"), "command": " ".join(["python"] + sys.argv),
               "realtime": notes, "rounds": args.rounds}
    with tempfile.TemporaryDirectory() as tmp:
        for rate, fd in ((2000.0, False), (5000.0, True)):
            # The synthetic peer answers each command, cycle by cycle, and cannot know which
            # deadlines the loop skipped: after an overrun its position lags the schedule and
            # its heartbeat the clock. Relax the innovation, heartbeat and overrun-streak
            # trips, or one VM stall would end the RUNNING path and the rest of the run would
            # time the cheaper FAULT path (the "cycles RUNNING" column shows it did not).
            sets = [f"loop.rate_hz={rate}", f"can.fd={'true' if fd else 'false'}",
                    f"reference.duration_s={max(args.seconds / args.rounds * 3, 1.0)}",
                    "safety.innovation_limit_m=1.0", "safety.max_overrun_streak=100000",
                    "safety.heartbeat_timeout_s=10.0",
                    "safety.amp_tracking_tolerance_A=100.0",   # the peer reports 0 A
                    "safety.latency_fault_margin_s=1.0",   # its replies: no rod, no latency
                    "safety.latency_error_limit_m=1.0"]
            cfg = load_config(sets=[*sets, 'reference.sync="time"'])
            sched = design_schedule(cfg)
            blocks = interleaved(cfg, sched, args.seconds, args.rounds, Path(tmp), rt)
            res = {name: summarize(blocks[name], blocks["bare"]) for name, _ in VARIANTS}
            for name in ("record_on", "record_rerun_on"):
                res[name]["round_p99_ratio_vs_off"] = summarize(
                    blocks[name], blocks["record_off"])["round_p99_ratio"]
            # within the schedule (its duration covers a block, not the whole run)
            warm_s = min(args.seconds, 0.9 * cfg.reference.duration_s)
            res["lockstep"] = lockstep_compute(cfg, sched, int(warm_s * rate))
            res["angle_path"] = angle_path(sets, sched, int(warm_s * rate), args.rounds)
            results[f"{rate:.0f}"] = res
    print(render(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


def _ratio(a, b):
    return a / b if b > 0 else float("inf")


def _spread(ratios) -> str:
    r = np.asarray(ratios)
    return f"{np.median(r):.2f} [{r.min():.2f}–{r.max():.2f}]"


def render(results) -> str:
    m = results["machine"]
    lines = [f"Machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}, numpy "
             f"{m['numpy']}; {results['date']}; `{results['command']}`; "
             f"{'; '.join(results['realtime'])}; {results['rounds']} interleaved rounds", "",
             "| rate | loop | lateness p50 µs | p99 µs | overrun rate | compute p50 µs | "
             "p99 µs | sensor→command p50 µs | p50 / bare | p99 / bare | p99 / bare per "
             "round: median [min–max] | cycles RUNNING |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for rate in ("2000", "5000"):
        res = results[rate]
        bare = res["bare"]
        for name, label in VARIANTS:
            r = res[name]
            comp = (f"{r['compute_p50_us']:.1f} | {r['compute_p99_us']:.1f} | "
                    f"{r['io_p50_us']:.1f}" if "compute_p50_us" in r else "– | – | –")
            running = f"{r['running_fraction']:.0%}" if "running_fraction" in r else "–"
            lines.append(
                f"| {rate} Hz | {label} | {r['lateness_p50_us']:.2f} | "
                f"{r['lateness_p99_us']:.1f} | {r['overrun_rate']:.4f} | {comp} | "
                f"{_ratio(r['lateness_p50_us'], bare['lateness_p50_us']):.2f} | "
                f"{_ratio(r['lateness_p99_us'], bare['lateness_p99_us']):.2f} | "
                f"{_spread(r['round_p99_ratio'])} | {running} |")
        off = res["record_off"]
        for name, label in (("record_on", "recording on / off"),
                            ("record_rerun_on", "recording + rerun on / off")):
            r = res[name]
            lines.append(f"| {rate} Hz | {label} | | | | | | | "
                         f"{_ratio(r['lateness_p50_us'], off['lateness_p50_us']):.2f} | "
                         f"{_ratio(r['lateness_p99_us'], off['lateness_p99_us']):.2f} | "
                         f"{_spread(r['round_p99_ratio_vs_off'])} | |")
    lines += ["", "| rate | lockstep back to back (warm caches) | compute p50 µs | p99 µs | "
              "sensor→command p50 µs |", "|---|---|---|---|---|"]
    for rate in ("2000", "5000"):
        w = results[rate]["lockstep"]
        lines.append(f"| {rate} Hz | {w['cycles']} cycles, {w['running_fraction']:.0%} "
                     f"RUNNING | {w['compute_p50_us']:.1f} | {w['compute_p99_us']:.1f} | "
                     f"{w['io_p50_us']:.1f} |")
    lines += ["", "| rate | warm cycle (lockstep, interleaved rounds) | compute p50 µs per round "
              "| mean µs per round | RUNNING | added: p50 / mean µs (median over rounds) |",
              "|---|---|---|---|---|---|"]
    for rate in ("2000", "5000"):
        a = results[rate]["angle_path"]
        for name, *_ in ANGLE_VARIANTS:
            v = a[name]
            added = "; ".join(
                f"{d['p50_us']:.2f} / {d['mean_us']:.2f} to {base.replace('_', ' + ')}"
                for base, d in v.get("added", {}).items()) or "–"
            lines.append(f"| {rate} Hz | {name.replace('_', ' + ')} | "
                         f"{', '.join(f'{x:.1f}' for x in v['p50_us'])} | "
                         f"{', '.join(f'{x:.1f}' for x in v['mean_us'])} | "
                         f"{min(v['running_fraction']):.0%} | {added} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
