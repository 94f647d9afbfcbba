"""Benchmark of whole realtime sessions: N runs of `rtctl sim --realtime` at the configured
rate (2 kHz by default), each next to a bare loop measured just before it in the same run.

    python tools/bench_realtime_sessions.py [--sessions 5] [--duration 10] [--bare-s 5]
        [--controller nonlinear-lqg] [--set KEY=VALUE ...] [--log DIR] [--json OUT]

Each session is `rtctl sim --realtime --json --duration D` in its own process, exactly as a
user types it, on the bus it picks itself (vcan0, else udp_multicast in a private network
namespace, else python-can-remote on 127.0.0.1): final state, cycles, overruns (deadlines
skipped), the loop's lateness p50/p99, truth RMS and max (the emulator's intersample truth
over the running window), the first fault's kind and when it came (seconds after RUNNING),
the share of its periods the emulator woke too late to publish (`plant-sim serve`'s own
count) and, in sync mode, its SYNC backlog (how long after its arrival the emulator handled a
SYNC, at most, and how many it handled more than 1 ms late: an emulator periods behind answers
with samples that old), and the time the hypervisor stole from each CPU during the session
(/proc/stat; the guest's clock runs on while its vCPU does not).
The schedule is designed once (cached under the log folder) before the first session.

The baseline is the loop's bare timing skeleton (`wait_for_cycle` on `MonotonicClock` with the
configured busy-wait tail and rate, the daemon's `[loop]` realtime settings, doing nothing),
run for `--bare-s` seconds right before each session on the same machine: its lateness
p50/p99/max, the deadlines it skipped and how often it lost the CPU for more than 1 ms. On a
shared VM this shows how much of a session's trouble the machine alone explains.

Prints a markdown table (for BENCHMARKS.md) and, with --json, writes every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rtctl.config import load_config
from rtctl.design.cache import cached_schedule
from rtctl.host.realtime import apply_realtime_settings, restore_gc
from rtctl.runtime.clock import MonotonicClock, wait_for_cycle
from rtctl.sim.run import SCHEDULE_KIND

#: A bare-loop wake this late counts as "lost the CPU" [ns].
LOST_CPU_NS = 1_000_000


def bare_loop(loop_cfg, seconds: float) -> dict:
    """The loop's timing skeleton for `seconds` at `loop_cfg.rate_hz`: lateness figures [µs],
    deadlines skipped, wakes later than LOST_CPU_NS."""
    clock = MonotonicClock(int(loop_cfg.busy_wait_us * 1e3))
    period_ns = int(round(1e9 / loop_cfg.rate_hz))
    n = max(1, int(seconds * loop_cfg.rate_hz))
    late = np.empty(n, dtype=np.int64)
    skipped = 0
    cpus = os.sched_getaffinity(0)
    apply_realtime_settings(loop_cfg)
    try:
        t0 = clock.now_ns() + period_ns
        k = 0
        for i in range(n):
            k, _, late_ns, missed = wait_for_cycle(clock, t0, k, period_ns)
            late[i] = late_ns + missed * period_ns         # the wake's own lateness
            skipped += int(missed)
            k += 1
    finally:
        restore_gc(loop_cfg)
        os.sched_setaffinity(0, cpus)
        if loop_cfg.sched_fifo:
            try:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
    us = late * 1e-3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "skipped": skipped, "cycles": n,
            "lost_cpu_1ms": int((late > LOST_CPU_NS).sum())}


def run_session(args, log_root: Path) -> dict:
    """One `rtctl sim --realtime --json` session in its own process; its report (exit 0: it
    ran, whatever its final state; 1 would be `--strict`'s for a session not DONE), or
    {"error": ...} for any other exit."""
    argv = [sys.executable, "-m", "rtctl.cli", "sim", "--realtime", "--json", "--quiet",
            "--log", str(log_root), "--duration", str(args.duration), "--controller",
            args.controller, *[a for s in args.sets for a in ("--set", s)]]
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True,
                          timeout=args.duration * 10 + 600)
    wall_s = time.perf_counter() - t0
    # exit 1 (under --strict) is a session that ran and did not end DONE: its report is out
    if done.returncode not in (0, 1) or not done.stdout.strip():
        return {"error": f"exit {done.returncode}: {done.stderr.strip()[-400:]}",
                "wall_s": wall_s}
    report = json.loads(done.stdout)
    report["bench_wall_s"] = wall_s
    return report


def summary(report: dict) -> dict:
    """The table's figures of one session report."""
    if "error" in report:
        return {"final_state": "ERROR", "error": report["error"]}
    running = [t["t_s"] for t in report["transitions"] if t["to"] == "RUNNING"]
    faults = report["faults"]
    fault_at = (faults[0]["t_s"] - running[0]) if faults and running else None
    return {"bus": report["bus"]["kind"], "final_state": report["final_state"],
            "cycles": report["cycles"], "overruns": report["overruns"],
            "lateness_p50_us": report["lateness_us"]["p50"],
            "lateness_p99_us": report["lateness_us"]["p99"],
            "truth_rms_um": _um(report["truth_rms_error_m"]),
            "truth_max_um": _um(report["truth_max_error_m"]),
            "fault": faults[0]["kind"] if faults else "", "fault_after_running_s": fault_at,
            "emulator_missed": _missed(report.get("emulator") or {}),
            "sync_backlog": _backlog(report.get("emulator") or {})}


def _backlog(emu: dict) -> str:
    """Sync mode: the emulator's SYNC backlog, max in ms and how many SYNCs waited > 1 ms."""
    if not emu.get("syncs"):
        return "–"
    worst_ms = emu.get("sync_backlog_max_us", 0.0) * 1e-3
    return f"{worst_ms:.1f} ({emu.get('sync_backlog_over_1ms', 0)})"


def _missed(emu: dict) -> float | None:
    """Share of the emulator's periods it woke too late to publish (physics only)."""
    total = emu.get("cycles", 0) + emu.get("missed", 0)
    return emu["missed"] / total if total else None


def _steal(ms: list[float] | None) -> str:
    return "–" if ms is None else " / ".join(f"{v:.0f}" for v in ms)


def _um(v) -> float | None:
    return None if v is None else v * 1e6


def _f(v, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def render(rows: list[dict], cfg, args) -> str:
    lines = [f"`python tools/bench_realtime_sessions.py --sessions {args.sessions} --duration "
             f"{args.duration:g}` — {cfg.loop.rate_hz:g} Hz, {args.controller}, "
             f"{platform.node()} ({os.cpu_count()} CPUs, load average "
             f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} at the end), "
             f"{time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC",
             "",
             "| run | bus | final | cycles | overruns | lateness p50/p99 µs | truth RMS µm | "
             "truth max µm | fault (s after RUNNING) | emulator missed | emulator SYNC backlog "
             "max ms (> 1 ms) | steal ms by CPU | bare loop p50/p99/max µs | bare skipped | "
             "bare > 1 ms |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, row in enumerate(rows, 1):
        s, b = row["session"], row["bare"]
        bare = (f"{b['p50_us']:.1f} / {b['p99_us']:.0f} / {b['max_us']:.0f} | {b['skipped']} | "
                f"{b['lost_cpu_1ms']}")
        if s["final_state"] == "ERROR":
            lines.append(f"| {i} | – | ERROR: {s['error'][:80]} | | | | | | | | | | {bare} |")
            continue
        fault = (f"{s['fault']} ({_f(s['fault_after_running_s'], '.3f')})" if s["fault"]
                 else "–")
        lines.append(f"| {i} | {s['bus']} | {s['final_state']} | {s['cycles']} | "
                     f"{s['overruns']} | {s['lateness_p50_us']:.1f} / "
                     f"{s['lateness_p99_us']:.0f} | {_f(s['truth_rms_um'], '.2f')} | "
                     f"{_f(s['truth_max_um'], '.2f')} | {fault} | "
                     f"{_f(s['emulator_missed'], '.0%')} | {s['sync_backlog']} | "
                     f"{_steal(s.get('steal_ms'))} | {bare} |")
    done = sum(r["session"]["final_state"] == "DONE" for r in rows)
    lines += ["", f"DONE in {done} of {len(rows)} runs."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sessions", type=int, default=5, help="number of sessions (default 5)")
    p.add_argument("--duration", type=float, default=10.0, help="reference duration [s]")
    p.add_argument("--bare-s", type=float, default=5.0,
                   help="bare loop before each session [s] (0: none)")
    p.add_argument("--controller", default="nonlinear-lqg")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--log", default="logs/bench-realtime", help="log folder (schedule cache)")
    p.add_argument("--json", dest="json_out", help="write every figure to this file")
    args = p.parse_args(argv)
    cfg = load_config(sets=[*args.sets, f"reference.duration_s={args.duration}"])
    log_root = Path(args.log)
    log_root.mkdir(parents=True, exist_ok=True)
    cached_schedule(cfg, SCHEDULE_KIND[args.controller], log_root / ".cache")   # design once
    rows = []
    for i in range(args.sessions):
        bare = bare_loop(cfg.loop, args.bare_s) if args.bare_s > 0 else None
        steal0 = steal_ms()
        report = run_session(args, log_root)
        steal1 = steal_ms()
        session = summary(report)
        session["steal_ms"] = (None if steal0 is None or steal1 is None
                               else [b - a for a, b in zip(steal0, steal1, strict=True)])
        rows.append({"session": session, "bare": bare or _no_bare(),
                     "log_dir": report.get("log_dir")})
        print(f"session {i + 1}/{args.sessions}: {rows[-1]['session']}", file=sys.stderr,
              flush=True)
    print(render(rows, cfg, args))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(rows, indent=2))
    return 0


def steal_ms(stat: Path = Path("/proc/stat")) -> list[float] | None:
    """Per CPU, the time the hypervisor ran something else while this guest's vCPU wanted to
    run (the steal column of /proc/stat, in USER_HZ ticks, as ms); None where there is none."""
    try:
        lines = stat.read_text().splitlines()
    except OSError:
        return None
    tick_ms = 1000.0 / os.sysconf("SC_CLK_TCK")
    out = [float(ln.split()[8]) * tick_ms for ln in lines
           if ln.startswith("cpu") and ln[3:4].isdigit() and len(ln.split()) > 8]
    return out or None


def _no_bare() -> dict:
    return {"p50_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan"),
            "skipped": 0, "cycles": 0, "lost_cpu_1ms": 0}


if __name__ == "__main__":
    sys.exit(main())
