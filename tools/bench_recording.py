"""Micro-benchmarks of the recording path, each against a baseline measured in the same run.

    python tools/bench_recording.py [--seconds 10] [--out-dir /tmp]

1. push cost: ``Ring.push`` and ``RecorderHandle.push`` (recorder process draining) versus a
   bare numpy slot assignment ``arr[i] = rec``.
2. encoding: the dtype-derived batch codec versus building protobuf objects field by field.
3. recorder throughput: records/s from ring to finished MCAP file, versus ``add_message`` of
   pre-encoded bytes into an in-memory mcap Writer (the floor of any MCAP writer in Python).
4. file size: MCAP bytes per minute at 2 kHz for each available compression, flushing every
   50 ms as the recorder does, and the cost of one flush (chunk close).
5. recorder CPU: the recorder process's CPU time (from /proc) while a 2 kHz producer feeds it
   for a few seconds, for two poll periods and with the rerun live view saving to a file;
   the baseline is the same producer's wall time (the share of one core).

Shared 2-core VMs are noisy: every figure is a median over repeats; read the ratios.
"""

from __future__ import annotations

import argparse
import io
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from rtctl.recording.codec import RecordCodec
from rtctl.recording.record import CYCLE_DTYPE, new_cycle_record
from rtctl.recording.recorder import RecorderConfig, RecorderHandle
from rtctl.recording.ring import Ring
from rtctl.recording.writer import McapLogWriter, SessionInfo, WriterConfig, session_metadata

RATE_HZ = 2000


def synthetic_cycles(n: int, seed: int) -> np.ndarray:
    """Plausible 2 kHz cycle records: 100 Hz reference, um-level noise, counters."""
    rng = np.random.default_rng(seed)
    out = np.zeros(n, dtype=CYCLE_DTYPE)
    k = np.arange(n)
    t_s = k / RATE_HZ
    ref = 50e-6 + 50e-6 * np.sin(2 * np.pi * 100 * t_s)
    out["t_ns"] = (t_s * 1e9).astype(np.int64) + 10**12
    out["cycle"] = k
    out["lateness_ns"] = rng.gamma(2.0, 5_000.0, n).astype(np.int64)
    out["compute_ns"] = rng.normal(40_000, 3_000, n).astype(np.int64)
    out["position_ref_m"] = ref
    out["position_meas_m"] = np.round((ref + rng.normal(0, 1e-6, n)) / 1e-8) * 1e-8
    out["u_star_A_per_m"] = 8e3 * np.sin(2 * np.pi * 100 * t_s + 0.3)
    out["du_A_per_m"] = rng.normal(0, 40, n)
    out["field_A_per_m"] = out["u_star_A_per_m"] + out["du_A_per_m"]
    out["current_cmd_A"] = out["field_A_per_m"] / 1e4
    out["est_position_m"] = ref + rng.normal(0, 0.3e-6, n)
    out["est_velocity_m_per_s"] = np.gradient(out["est_position_m"]) * RATE_HZ
    out["innovation_m"] = rng.normal(0, 0.5e-6, n)
    out["state"] = 2
    out["rejected"][:, 1] = np.cumsum(rng.random(n) < 1e-3)
    out["flags"] = 1
    return out


def per_call_ns(fn, n_calls: int, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean cost of ``fn()`` over ``n_calls`` calls [ns]."""
    return statistics.median(_means_ns(fn, n_calls, repeats))


def _means_ns(fn, n_calls: int, repeats: int) -> list[float]:
    """Mean cost of ``fn()`` [ns] in each of ``repeats`` runs of ``n_calls`` calls."""
    means = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(n_calls):
            fn()
        means.append((time.perf_counter_ns() - t0) / n_calls)
    return means


def median_and_min_ns(fn, n_calls: int, repeats: int = 15) -> tuple[float, float]:
    """(median, min) over repeats of the mean per-call cost [ns]; min ~ the unloaded cost."""
    means = _means_ns(fn, n_calls, repeats)
    return statistics.median(means), min(means)


def bench_push(out_dir: Path) -> None:
    """Push cost versus a bare numpy slot assignment."""
    n = 5_000
    rec = new_cycle_record()
    rec["position_meas_m"] = 1e-6
    arr = np.zeros(1 << 15, dtype=CYCLE_DTYPE)
    slot = [0]

    def bare_assign():  # same work as a push minus the ring bookkeeping
        slot[0] = (slot[0] + 1) & 0x7FFF
        arr[slot[0]] = rec

    ring = Ring.create(1 << 15, CYCLE_DTYPE, "bench")

    def ring_push():
        if not ring.push(rec):
            ring.pop_batch(1 << 15)

    results = {"bare numpy slot assignment": median_and_min_ns(bare_assign, n)}
    results["Ring.push (no consumer)"] = median_and_min_ns(ring_push, n)
    ring.close()
    ring.unlink()
    handle = RecorderHandle(RecorderConfig(path=out_dir / "bench_push.mcap", ring_capacity=1 << 17))
    handle.start()
    results["RecorderHandle.push, recorder on"] = median_and_min_ns(lambda: handle.push(rec), n)
    stats = handle.stop(timeout_s=30)
    base_med, base_min = results["bare numpy slot assignment"]
    print("1. push cost per call [ns], median / min of 15 x 5k calls")
    for name, (med, low) in results.items():
        print(
            f"   {name:34s} {med:6.0f} / {low:5.0f}  x{med / base_med:.2f} / x{low / base_min:.2f}"
        )
    print(f"   (target <= 3000 ns; dropped while benchmarking: {stats.cycles_dropped})")


def bench_encode() -> None:
    """Batch codec versus protobuf objects built one by one."""
    codec = RecordCodec(CYCLE_DTYPE, "CycleRecord")
    batch = synthetic_cycles(2_000, seed=1)

    def slow():
        for rec in batch:
            msg = codec.message_class()
            for name in CYCLE_DTYPE.names:
                if name == "rejected":
                    msg.rejected.extend(rec[name].tolist())
                else:
                    setattr(msg, name, rec[name].item())
            msg.SerializeToString()

    fast_ns = per_call_ns(lambda: codec.encode(batch), 1, repeats=9) / len(batch)
    slow_ns = per_call_ns(slow, 1, repeats=3) / len(batch)
    print("2. protobuf encoding per record")
    print(f"   protobuf objects, field by field {slow_ns:7.0f} ns  (baseline)")
    print(f"   dtype-derived batch codec       {fast_ns:8.0f} ns  x{fast_ns / slow_ns:.3f}")


def bench_throughput(out_dir: Path, n: int) -> None:
    """Ring -> recorder process -> finished file, versus bare add_message into memory."""
    cycles = synthetic_cycles(n, seed=2)
    codec = RecordCodec(CYCLE_DTYPE, "CycleRecord")
    datas = codec.encode(cycles)
    w = Writer(io.BytesIO(), compression=CompressionType.LZ4)
    w.start()
    cid = w.register_channel("/cycle", "protobuf", w.register_schema("x", "protobuf", b""))
    t0 = time.perf_counter()
    for t_ns, data in zip(cycles["t_ns"].tolist(), datas, strict=True):
        w.add_message(cid, t_ns, data, t_ns)
    w.finish()
    bare_rps = n / (time.perf_counter() - t0)
    handle = RecorderHandle(RecorderConfig(path=out_dir / "bench_tp.mcap", ring_capacity=1 << 18))
    handle.start()
    t0 = time.perf_counter()
    for rec in cycles:
        handle.push(rec)
    stats = handle.stop(timeout_s=120)
    rec_rps = stats.cycles_written / (time.perf_counter() - t0)
    print(f"3. recorder throughput ({n} records, lz4)")
    print(f"   bare mcap add_message in memory {bare_rps:9.0f} rec/s  (baseline)")
    print(f"   ring -> recorder -> file        {rec_rps:9.0f} rec/s  x{rec_rps / bare_rps:.2f}")
    print(f"   = {rec_rps / RATE_HZ:.0f}x the 2 kHz rate; max flush {stats.max_flush_ms:.1f} ms")


def bench_size(out_dir: Path, seconds: float) -> None:
    """Bytes per minute at 2 kHz per compression, flushing every 50 ms (100 records)."""
    n = int(seconds * RATE_HZ)
    cycles = synthetic_cycles(n, seed=3)
    raw_per_min = CYCLE_DTYPE.itemsize * RATE_HZ * 60
    print(f"4. MCAP size at 2 kHz, flush every 50 ms ({seconds:.0f} s simulated)")
    print(f"   raw records                     {raw_per_min / 1e6:7.2f} MB/min  (baseline)")
    meta = session_metadata(SessionInfo(), "bench")
    for compression in ("none", "lz4", "zstd"):
        path = out_dir / f"bench_{compression}.mcap"
        try:
            w = McapLogWriter(WriterConfig(path=path, compression=compression), meta)
        except Exception as exc:  # noqa: BLE001 - zstandard may be missing
            print(f"   {compression:5s} unavailable ({exc})")
            continue
        flush_ns = []
        t0 = time.perf_counter()
        for i in range(0, n, 100):
            w.write_cycles(cycles[i : i + 100])
            flush_ns.append(w.flush())
        w.close()
        cpu_s = time.perf_counter() - t0
        per_min = path.stat().st_size / seconds * 60
        print(
            f"   {compression:5s} {per_min / 1e6:7.2f} MB/min  x{per_min / raw_per_min:.2f}"
            f"   flush median {statistics.median(flush_ns) / 1e3:6.0f} us,"
            f" max {max(flush_ns) / 1e6:5.1f} ms; recorder CPU {cpu_s / seconds * 100:4.1f} %"
        )


def _cpu_s(pid: int) -> float:
    """CPU seconds of a process so far (Linux /proc schedstat: nanoseconds on a CPU; the
    utime/stime ticks of /proc/<pid>/stat are 10 ms, ~0.3 % of a core over 3 s)."""
    return int(Path(f"/proc/{pid}/schedstat").read_text().split()[0]) * 1e-9


def bench_recorder_cpu(out_dir: Path, seconds: float) -> None:
    """Recorder CPU share at 2 kHz for poll periods and the rerun live view."""
    print(f"5. recorder process CPU while fed at 2 kHz ({seconds:g} s each, share of one core)")
    rec = new_cycle_record()
    for label, poll_s, rerun in (("poll 2 ms", 0.002, ""), ("poll 5 ms (default)", 0.005, ""),
                                 ("poll 5 ms + rerun save", 0.005,
                                  f"save:{out_dir / 'cpu.rrd'}")):
        h = RecorderHandle(RecorderConfig(path=out_dir / "cpu.mcap", poll_period_s=poll_s,
                                          rerun=rerun))
        h.start()
        c0, t0, k = _cpu_s(h.pid), time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            rec["cycle"], rec["t_ns"] = k, k * 500_000
            h.push(rec)
            k += 1
            while time.monotonic() < t0 + k / RATE_HZ:
                pass
        share = (_cpu_s(h.pid) - c0) / (time.monotonic() - t0)
        stats = h.stop(20.0)
        print(f"   {label:27s} {share:6.1%} of a core  ({stats.cycles_written} written, "
              f"{stats.cycles_dropped} dropped)")


def main() -> None:
    """Run all benchmarks and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated 2 kHz run [s]")
    parser.add_argument("--records", type=int, default=200_000, help="throughput test size")
    parser.add_argument("--out-dir", type=Path, default=None, help="scratch directory")
    parser.add_argument("--cpu-seconds", type=float, default=4.0,
                        help="length of each recorder-CPU run [s]")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="rtctl-bench-") as tmp:
        out_dir = args.out_dir or Path(tmp)
        bench_push(out_dir)
        bench_encode()
        bench_throughput(out_dir, args.records)
        bench_size(out_dir, args.seconds)
        bench_recorder_cpu(out_dir, args.cpu_seconds)


if __name__ == "__main__":
    main()
