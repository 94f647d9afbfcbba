"""One entry point that regenerates every figure of BENCHMARKS.md.

    python tools/benchmarks.py [--quick] [--out BENCHMARKS.generated.md]

Runs each benchmark tool in its own process (so one's load does not linger into the next)
and collects their markdown output with the machine, the date and the command of each. Each
tool reports ratios against a baseline it measures in the same run; absolute times on these
shared 2-core VMs drift from run to run.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

TOOLS = Path(__file__).resolve().parent

#: (title, full arguments, quick arguments)
BENCHES = (
    ("Design solve time against horizon and elements", ["bench_design.py"],
     ["bench_design.py", "--quick"]),
    ("Emulator cost per period and lockstep real-time factor", ["bench_plant_sim.py"],
     ["bench_plant_sim.py", "--periods", "1000", "--repeats", "2", "--realtime-s", "1"]),
    ("Loop lateness, overruns, recording on/off, compute per cycle",
     ["bench_loop.py", "--fifo", "--mlockall"],
     ["bench_loop.py", "--seconds", "1", "--rounds", "3", "--fifo", "--mlockall"]),
    ("Recording: ring push, recorder throughput, MCAP bytes per minute",
     ["bench_recording.py"], ["bench_recording.py", "--seconds", "2", "--records", "20000"]),
    ("Learning: per-cycle cost", ["bench_learning.py"],
     ["bench_learning.py", "--cycles", "20000", "--repeats", "2"]),
    ("Tracking against the baselines", ["compare_baselines.py"],
     ["compare_baselines.py", "--quick"]),
)


def run_one(title: str, args: list[str]) -> str:
    cmd = [sys.executable, str(TOOLS / args[0]), *args[1:]]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    shown = "python tools/" + " ".join(args)
    body = proc.stdout.strip() if proc.returncode == 0 else (
        f"FAILED (exit {proc.returncode}):\n\n```\n{proc.stderr.strip()[-2000:]}\n```")
    return f"## {title}\n\nCommand: `{shown}` ({wall:.0f} s)\n\n{body}\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short versions of every benchmark")
    ap.add_argument("--out", type=Path, help="also write the markdown here")
    args = ap.parse_args(argv)
    head = (f"# Benchmarks (generated)\n\nMachine: {platform.platform()}, {os.cpu_count()} "
            f"CPUs, Python {platform.python_version()}; {time.strftime('%Y-%m-%d %H:%M')}; "
            f"`python tools/benchmarks.py{' --quick' if args.quick else ''}`\n")
    parts = [head]
    for title, full, quick in BENCHES:
        print(f"running: {title}", file=sys.stderr, flush=True)
        parts.append(run_one(title, quick if args.quick else full))
    text = "\n".join(parts)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
