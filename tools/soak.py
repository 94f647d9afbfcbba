"""Soak: a long realtime session, memory of every process sampled, dropped records and
overruns counted against a bare loop measured in the same run. A benchmark, not a test.

    python tools/soak.py [--minutes 10] [--rate-hz 500] [--sample-s 5] [--json OUT]

Processes, each its own, on loopback only: a python-can-remote server bound to 127.0.0.1,
`plant-sim serve` (the emulator) and `rtctl run` (controller + its recorder process). The
daemon is not autostarted: this driver plays the schedule again and again over the control
socket (ARMED → `start` → RUNNING → DONE → `arm` → ARMED → ...), and clears a fault if one
happens (counted and reported). Every --sample-s seconds it reads VmRSS of the four
processes from /proc/PID/status and the daemon's status.

Before and after the session, a bare loop — the same absolute-deadline sleep + busy-wait
tail and skip-and-count as `ControlLoop.run`, doing nothing — runs at the same rate in its
own process for --bare-s/2 seconds each: the machine's own overrun rate, to compare with the
loop's (two of them bracket load that changed during the run; the load average is printed).
The result is a markdown section on stdout (and the figures as JSON with --json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

SETS = ("plant_sim.hysteresis_points=32", "reference.duration_s=2.0", "reference.ramp_s=0.2",
        "reference.rpm=600", "loop.busy_wait_us=300", "safety.heartbeat_timeout_s=0.1",
        "safety.sensor_timeout_cycles=50", "plant_sim.watchdog_s=0.05",
        "safety.innovation_limit_m=1e-4", "design.delay_s=0.002")


# ----------------------------------------------------------------- bare loop
def bare_loop(seconds: float, rate_hz: float, busy_wait_us: float) -> dict:
    """The loop's timing skeleton doing nothing: overruns = deadlines skipped."""
    from rtctl.runtime.clock import MonotonicClock, wait_for_cycle

    clock = MonotonicClock(int(busy_wait_us * 1e3))
    period = int(round(1e9 / rate_hz))
    t0 = clock.now_ns() + period
    n_total = int(seconds * rate_hz)
    k = cycles = overruns = episodes = 0
    late = np.zeros(n_total + 1, dtype=np.int64)
    while k < n_total:
        k, _, lateness, skipped = wait_for_cycle(clock, t0, k, period)
        overruns += int(skipped)
        episodes += int(skipped > 0)
        late[cycles] = lateness
        cycles += 1
        k += 1
    lat = late[:cycles] / 1e3
    return {"seconds": seconds, "cycles": cycles, "overruns": overruns, "episodes": episodes,
            "lateness_us": {"p50": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                            "max": float(lat.max())}}


# ----------------------------------------------------------------- processes
def rss_mb(pid: int | None) -> float:
    if pid is None:
        return float("nan")
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def recorder_pid(daemon: int) -> int | None:
    for pid in children(daemon):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "spawn_main" in cmd and "resource_tracker" not in cmd:
            return pid
    return None


def start_remote(log: Path) -> tuple[subprocess.Popen, str]:
    """The loopback python-can-remote server `rtctl sim --realtime` uses (log in log's folder)."""
    from rtctl.sim.realtime import RealtimeError, start_remote_server

    try:
        return start_remote_server(log.parent)
    except RealtimeError as e:
        raise SystemExit(f"soak: {e}") from None


def stop(proc: subprocess.Popen, timeout_s: float = 30.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait(10)


def flags(sets) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


# ----------------------------------------------------------------- session
class Session:
    """Remote server, emulator and daemon for `seconds`, with the play/sample driver."""

    def __init__(self, work: Path, sets: tuple[str, ...], schedule: Path,
                 controller: str) -> None:
        self.work, self.sets, self.schedule = work, sets, schedule
        self.controller = controller
        self.sock = Path(tempfile.mkdtemp(prefix="soak-")) / "ctl.sock"
        self.samples: list[dict] = []
        self.plays = self.faults = self.clears = 0
        self.fault_causes: list[str] = []

    def start(self, seconds: float) -> None:
        w = self.work
        self.remote, url = start_remote(w / "can_remote.log")
        self.emu = subprocess.Popen(
            [sys.executable, "-m", "plant_sim.cli", "serve", "--interface", "remote",
             "--channel", url, "--no-log", "--json", *flags(self.sets)],
            stdout=open(w / "emulator.out", "w"), stderr=open(w / "emulator.err", "w"))
        time.sleep(1.0)
        self.ctl = subprocess.Popen(
            [sys.executable, "-m", "rtctl.cli", "run", "--schedule", str(self.schedule),
             "--interface", "remote", "--channel", url, "--log", str(w / "ctl"), "--socket",
             str(self.sock), "--max-seconds", f"{seconds:.1f}", "--controller",
             self.controller, *flags(self.sets)],
            stdout=open(w / "daemon.out", "w"), stderr=open(w / "daemon.err", "w"))

    def status(self) -> dict | None:
        from rtctl.runtime.control_socket import send_command
        try:
            reply = send_command(self.sock, "status", timeout_s=1.0)
        except (OSError, ValueError):
            return None
        return reply.get("status") if reply.get("ok") else None

    def request(self, cmd: str) -> None:
        from rtctl.runtime.control_socket import send_command
        try:
            send_command(self.sock, cmd, timeout_s=1.0)
        except (OSError, ValueError):
            pass

    def drive(self, sample_s: float, say) -> None:
        """Play, re-arm, clear and sample until the daemon exits by itself."""
        t0 = time.monotonic()
        next_sample = t0
        last_state = ""
        while self.ctl.poll() is None:
            s = self.status()
            state = s["state"] if s else ""
            if state == "ARMED":
                self.request("start")
            elif state == "DONE":
                self.request("arm")
            elif state == "FAULT":
                if last_state != "FAULT":
                    self.faults += 1
                    self.fault_causes.append(s.get("last_fault", ""))
                self.request("clear")
                self.clears += 1
            if state == "RUNNING" and last_state != "RUNNING":
                self.plays += 1
            last_state = state or last_state
            now = time.monotonic()
            if now >= next_sample and s is not None:
                self.samples.append(self.sample(now - t0, s))
                next_sample += sample_s
                if len(self.samples) % 12 == 1:
                    say(f"soak: {now - t0:6.0f} s  {state:7s}  plays {self.plays}  "
                        f"overruns {s['overruns']}  daemon RSS "
                        f"{self.samples[-1]['rss_mb']['controller']:.1f} MB")
            time.sleep(0.05)

    def sample(self, t_s: float, status: dict) -> dict:
        pids = {"controller": self.ctl.pid, "recorder": recorder_pid(self.ctl.pid),
                "emulator": self.emu.pid, "remote server": self.remote.pid}
        return {"t_s": t_s, "rss_mb": {k: rss_mb(p) for k, p in pids.items()},
                "cycles": status["cycles"], "overruns": status["overruns"],
                "dropped": status["dropped_records"], "load_1min": os.getloadavg()[0]}

    def abort(self) -> None:
        """Stop everything (daemon first: it ramps to zero and finishes its log)."""
        for name in ("ctl", "emu", "remote"):
            proc = getattr(self, name, None)
            if proc is not None:
                stop(proc)

    def finish(self) -> dict:
        rc = self.ctl.wait(60)
        stop(self.emu)
        stop(self.remote)
        try:
            self.sock.parent.rmdir()
        except OSError:
            pass
        return {"daemon_exit": rc,
                "daemon_out": (self.work / "daemon.out").read_text(),
                "daemon_err": (self.work / "daemon.err").read_text()}


# ----------------------------------------------------------------- analysis
def memory_table(samples: list[dict], warmup_s: float) -> dict:
    """Per process: RSS at the first sample after warm-up, at the end, growth, slope."""
    out = {}
    use = [s for s in samples if s["t_s"] >= warmup_s] or samples
    t = np.array([s["t_s"] for s in use]) / 60.0
    for name in use[0]["rss_mb"]:
        r = np.array([s["rss_mb"][name] for s in use])
        ok = np.isfinite(r)
        slope = float(np.polyfit(t[ok], r[ok], 1)[0]) if ok.sum() >= 3 else float("nan")
        out[name] = {"start_mb": float(r[ok][0]) if ok.any() else float("nan"),
                     "end_mb": float(r[ok][-1]) if ok.any() else float("nan"),
                     "peak_mb": float(r[ok].max()) if ok.any() else float("nan"),
                     "growth_mb": float(r[ok][-1] - r[ok][0]) if ok.any() else float("nan"),
                     "slope_mb_per_min": slope}
    return out


def log_check(log_dir: Path) -> dict:
    from rtctl.recording.reader import read_cycles

    logs = sorted(log_dir.glob("*.mcap"))
    if len(logs) != 1:
        return {"files": len(logs)}
    log = read_cycles(logs[0])
    c = log.cycles
    gaps = np.diff(c["cycle"]) - 1
    return {"files": 1, "complete": bool(log.complete), "records": int(c.size),
            "missing_cycles": int(gaps[gaps > 0].sum())        # skips before record 0 are
                              - (int(c["overruns"][-1]) - int(c["overruns"][0])),  # not gaps
            "overruns": int(c["overruns"][-1]), "dropped": int(c["dropped_records"][-1]),
            "bytes": logs[0].stat().st_size}


def final_line(out: str) -> dict:
    from rtctl.runtime.daemon import final_counts
    return final_counts(out) or {}


def per_10k(overruns: int, cycles: int) -> float:
    return 1e4 * overruns / cycles if cycles else float("nan")


def markdown(r: dict) -> str:
    f, lg = r["final"], r["log"]
    causes = ", ".join(f"{c} {n}" for c, n in Counter(r["fault_causes"]).most_common())
    lines = [
        f"### Soak: {r['minutes']:g} min realtime session at {r['rate_hz']:g} Hz",
        "",
        f"`python tools/soak.py --minutes {r['minutes']:g} --rate-hz {r['rate_hz']:g} "
        f"--controller {r['controller']}` on "
        f"{r['machine']} ({os.cpu_count()} cores), {r['date']}. Controller (`rtctl run`, its "
        f"recorder process), emulator (`plant-sim serve`) and a python-can-remote server on "
        f"127.0.0.1, each its own process; the schedule ({r['schedule_s']:g} s) played "
        f"{r['plays']} times over the control socket.",
        "",
        "| process | RSS after warm-up MB | RSS at end MB | peak MB | growth MB | "
        "growth MB/min |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, m in r["memory"].items():
        lines.append(f"| {name} | {m['start_mb']:.1f} | {m['end_mb']:.1f} | {m['peak_mb']:.1f} "
                     f"| {m['growth_mb']:+.2f} | {m['slope_mb_per_min']:+.3f} |")
    lines += [
        "",
        f"(warm-up {r['warmup_s']:g} s excluded; {len(r['samples'])} samples every "
        f"{r['sample_s']:g} s; slope = least-squares fit.)",
        "",
        "| | cycles | overruns (deadlines skipped) | per 10⁴ cycles | late wake-ups ≥ 1 period "
        "| lateness p50 / p99 / max µs |",
        "| --- | --- | --- | --- | --- | --- |",
        *[f"| bare loop {when} ({b['seconds']:g} s, same rate, nothing to do) | "
          f"{b['cycles']} | {b['overruns']} | {per_10k(b['overruns'], b['cycles']):.2f} | "
          f"{b['episodes']} | {b['lateness_us']['p50']:.1f} / {b['lateness_us']['p99']:.1f} "
          f"/ {b['lateness_us']['max']:.0f} |"
          for when, b in zip(("before", "after"), r["bare"], strict=True)],
        f"| controller loop | {f.get('cycles', '?')} | {f.get('overruns', '?')} | "
        f"{per_10k(f.get('overruns', 0), f.get('cycles', 0)):.2f} | — | "
        f"{r['lateness']} |",
        "",
        f"Records: {f.get('written', '?')} written, {f.get('dropped', '?')} dropped by the ring, "
        f"{lg.get('missing_cycles', '?')} cycles missing from the log beyond the skipped "
        f"deadlines; the MCAP file is {'complete' if lg.get('complete') else 'NOT complete'} "
        f"({lg.get('bytes', 0) / 1e6:.1f} MB). Faults (cleared, play resumed): {r['faults']}"
        f"{' (' + causes + ')' if causes else ''}; daemon "
        f"exit {r['daemon_exit']}. Load average (1 min) before / mean during / after: "
        f"{' / '.join(f'{x:.2f}' for x in r['load_1min'])} (the rig itself keeps ~2 cores "
        f"busy; more means other work shared the machine).",
    ]
    return "\n".join(lines) + "\n"


def lateness_text(log_dir: Path) -> str:
    from rtctl.recording.reader import read_cycles

    logs = sorted(log_dir.glob("*.mcap"))
    if len(logs) != 1:
        return "—"
    lat = read_cycles(logs[0]).cycles["lateness_ns"] / 1e3
    return (f"{np.median(lat):.1f} / {np.percentile(lat, 99):.1f} / {lat.max():.0f}"
            if lat.size else "—")


# ----------------------------------------------------------------- main
def say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_bare(seconds: float, rate_hz: float) -> dict:
    """The bare loop in a fresh process (as the daemon is)."""
    say(f"soak: bare loop for {seconds:g} s at {rate_hz:g} Hz")
    return json.loads(subprocess.run(
        [sys.executable, __file__, "--bare", "--minutes", str(seconds / 60.0), "--rate-hz",
         str(rate_hz)], capture_output=True, text=True, check=True).stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="session length (default 10)")
    ap.add_argument("--rate-hz", type=float, default=500.0,
                    help="loop and emulator rate (default 500, the realtime tests' rate)")
    ap.add_argument("--sample-s", type=float, default=5.0, help="RSS sampling period")
    ap.add_argument("--controller", default="nonlinear-lqg",
                    help="rtctl run --controller (default nonlinear-lqg)")
    ap.add_argument("--bare-s", type=float, default=None,
                    help="bare-loop baseline length, half before and half after the session "
                         "(default 10 %% of the session, ≥ 30 s)")
    ap.add_argument("--warmup-s", type=float, default=None,
                    help="left out of the memory fit (default 10 %% of the session, ≥ 20 s)")
    ap.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    ap.add_argument("--keep", metavar="DIR", help="keep logs and outputs in DIR")
    ap.add_argument("--bare", action="store_true", help=argparse.SUPPRESS)  # child mode
    args = ap.parse_args()
    seconds = args.minutes * 60.0
    busy_us = 300.0
    if args.bare:
        print(json.dumps(bare_loop(seconds, args.rate_hz, busy_us)))
        return
    bare_s = args.bare_s if args.bare_s is not None else max(30.0, 0.1 * seconds)
    warmup_s = args.warmup_s if args.warmup_s is not None else max(20.0, 0.1 * seconds)
    sets = (f"loop.rate_hz={args.rate_hz:g}", *SETS)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="rtctl-soak-"))
    work.mkdir(parents=True, exist_ok=True)

    from rtctl.config import load_config
    from rtctl.design.pipeline import design_schedule
    from rtctl.design.schedule import save_schedule

    say(f"soak: designing the schedule ({work})")
    cfg = load_config(sets=list(sets))
    schedule = work / "soak.schedule"
    save_schedule(design_schedule(cfg), schedule)
    load = [os.getloadavg()[0]]
    bare = [run_bare(bare_s / 2, args.rate_hz)]
    say(f"soak: session for {args.minutes:g} min")
    sess = Session(work, sets, schedule, args.controller)
    try:
        sess.start(seconds)
        sess.drive(args.sample_s, say)
    except BaseException:
        sess.abort()
        raise
    end = sess.finish()
    load += [float(np.mean([x["load_1min"] for x in sess.samples] or [np.nan])),
             os.getloadavg()[0]]
    bare.append(run_bare(bare_s / 2, args.rate_hz))
    result = {
        "minutes": args.minutes, "rate_hz": args.rate_hz, "sample_s": args.sample_s,
        "controller": args.controller,
        "warmup_s": warmup_s, "schedule_s": cfg.reference.duration_s,
        "machine": f"{platform.system()} {platform.machine()} Python "
                   f"{platform.python_version()}",
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "bare": bare, "load_1min": load,
        "final": final_line(end["daemon_out"]), "log": log_check(work / "ctl"),
        "lateness": lateness_text(work / "ctl"),
        "memory": memory_table(sess.samples, warmup_s), "samples": sess.samples,
        "plays": sess.plays, "faults": sess.faults, "fault_causes": sess.fault_causes,
        "daemon_exit": end["daemon_exit"],
    }
    if end["daemon_exit"] != 0 or "Traceback" in end["daemon_err"]:
        say(f"soak: daemon exit {end['daemon_exit']}:\n{end['daemon_err'][-2000:]}")
    print(markdown(result), end="")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    if not args.keep:
        say(f"soak: outputs in {work} (remove when done, or pass --keep DIR)")


if __name__ == "__main__":
    main()
