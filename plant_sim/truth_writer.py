"""The truth log of `plant-sim serve` written by a child process fed through shared memory.

The realtime loop's process only pushes: per control period `TruthRingSink.append` (called by
`Emulator.advance`, as `TruthLog.append` is in lockstep) copies the period into one
`truthlog.period_dtype` record and pushes it into an SPSC `rtctl.recording.ring.Ring`
(never blocks: a full ring drops the period and counts it). Encoding, compression and file
I/O run in the writer process (`truth_writer_main`, started with the ``spawn`` method), the
same pattern as the controller's recorder (rtctl/recording/recorder_process.py):

    loop process                                  writer process
    advance → sink.append → ring.push   ──ring──► pop → TruthLog.write_periods (one chunk,
    every ~0.1 s: TruthWriter.check()             flushed, every flush_period_s) → status
    stop: stop_requested, join, unlink ◄─status── phase, heartbeat, counters, first error

The status block is `rtctl.recording.status.SharedStatus` read with truth meanings:
``cycles_written`` / ``cycles_discarded`` count control periods (each `substeps` records),
``flushes`` chunks written, ``max_flush_ns`` the longest chunk write.

Loss bounds. A SIGKILL of the writer loses at most ~flush_period_s + poll_period_s of periods
(flushed chunks survive, the file has no summary). The writer's death is detected by
`TruthWriter.check` (the serve loop polls it at ~10 Hz) and reported; the ring then fills and
further periods are counted as dropped. Stopping: ``stop_requested`` or the parent's death
make the writer drain the ring, write the rest and finish the file (summary, index). SIGINT
is ignored and SIGTERM only stops it after `sigterm_grace_s`, so that a signal to the whole
process group (Ctrl-C, systemd) stops the loop first and the writer drains everything after it.
A write error (ENOSPC, EIO …) is recorded with its errno; the writer abandons the file and
keeps draining, discarding and counting, so that the producer never fills up.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from plant_sim.plant import PeriodSamples
from plant_sim.truthlog import TruthLayout, TruthLog, period_dtype
from rtctl.recording.ring import Ring
from rtctl.recording.status import RecorderPhase, SharedStatus, stop_child


class TruthWriterError(RuntimeError):
    """The truth writer process could not be started (the message says why)."""


@dataclass(frozen=True)
class TruthWriterConfig:
    """Everything the writer process needs (picklable; passed to the child).

    Attributes:
        path: the truth MCAP file.
        layout: `truthlog.truth_layout(plant)`.
        config_toml: effective configuration (file metadata `config`).
        session: extra `plant_sim` metadata.
        ring_seconds: ring capacity in control periods of loop time [s] (rounded up to a
            power of two): how long the writer may stall before periods are dropped.
        flush_period_s: write a chunk at least this often [s] (SIGKILL loss bound).
        poll_period_s: sleep between passes when the ring is nearly empty [s].
        max_chunk_periods: periods per chunk at most (and popped per pass).
        start_method: ``"spawn"`` or ``"forkserver"``.
        start_timeout_s: how long `start` waits for the writer to open the file [s].
        sigterm_grace_s: after a SIGTERM the writer still drains for this long [s] unless
            the parent asks it to stop (or dies) first.
        heartbeat_timeout_s: a running writer whose last pass is older than this is
            reported as hung by `check` [s] (a chunk write takes milliseconds).
    """

    path: Path
    layout: TruthLayout
    config_toml: str = ""
    session: dict[str, str] = field(default_factory=dict)
    ring_seconds: float = 4.0
    flush_period_s: float = 0.05
    poll_period_s: float = 0.005
    max_chunk_periods: int = 1024
    start_method: str = "spawn"
    start_timeout_s: float = 20.0
    sigterm_grace_s: float = 2.0
    heartbeat_timeout_s: float = 1.0

    def ring_capacity(self) -> int:
        """Ring slots: ring_seconds of periods, a power of two, at least 64."""
        periods = int(np.ceil(self.ring_seconds * 1e9 / self.layout.period_ns))
        return max(64, 1 << max(0, periods - 1).bit_length())


@dataclass
class TruthWriterStats:
    """Counters of one truth writer (control periods; records = periods × substeps)."""
    path: str
    periods_pushed: int = 0        # offered by the loop (stored + dropped)
    periods_dropped: int = 0       # ring full: never stored
    periods_written: int = 0       # in the file
    periods_discarded: int = 0     # drained but not written (after a write error)
    periods_unread: int = 0        # left in the ring when the writer stopped
    records_written: int = 0
    chunks: int = 0
    max_chunk_write_ms: float = 0.0
    bytes_written: int = 0
    error_count: int = 0
    last_errno: int = 0
    error_text: str = ""
    phase: str = "STARTING"
    exitcode: int | None = None

    @property
    def complete(self) -> bool:
        """Every period pushed is in a finished file."""
        return (self.phase == RecorderPhase.FINISHED.name and self.error_count == 0
                and self.periods_written == self.periods_pushed)

    def as_dict(self) -> dict:
        return {**asdict(self), "complete": self.complete}


class TruthRingSink:
    """Producer side, in the loop's process: `append` has `TruthLog.append`'s signature.

    One record per period, built in a preallocated slot-sized buffer (no allocation besides
    numpy's scalar temporaries) and pushed; a full ring drops it (counted by the ring)."""

    def __init__(self, ring: Ring, substeps: int) -> None:
        self._ring = ring
        self._one = np.zeros(1, dtype=period_dtype(substeps))
        self._void = self._one[0]                    # a view of the buffer: push copies it
        self._ints = self._one.view(np.int64)        # cycle, t_ns, fault_mask, floats …
        self._floats = self._one["samples"][0]       # (fields, substeps) view
        if self._ring.dtype != self._one.dtype:
            raise ValueError("ring dtype is not the truth period record")

    def append(self, cycle: int, t_ns: int, samples: PeriodSamples, fault_mask: int) -> bool:
        """Copy one period into the ring; False (and counted) if the ring was full."""
        ints = self._ints
        ints[0] = cycle
        ints[1] = t_ns
        ints[2] = fault_mask
        self._floats[...] = samples
        return self._ring.push(self._void)

    def close(self) -> None:
        """Nothing to do (the `TruthWriter` owns the ring and finishes the file)."""


class TruthWriter:
    """Parent-side handle: shared blocks, the writer process, its health and final stats."""

    def __init__(self, config: TruthWriterConfig) -> None:
        self.config = config
        self.path = Path(config.path)
        self._ring: Ring | None = None
        self._status: SharedStatus | None = None
        self._proc = None
        self._final: TruthWriterStats | None = None
        self.sink: TruthRingSink | None = None

    def start(self) -> None:
        """Create the ring and status block, start the writer, wait until the file is open.

        Raises `TruthWriterError` (shared memory released) if the writer does not come up,
        e.g. the file cannot be created; an `OSError` from it keeps its errno in `.errno`."""
        if self._proc is not None:
            raise TruthWriterError("truth writer already started")
        cfg = self.config
        try:
            self._ring = Ring.create(cfg.ring_capacity(), period_dtype(cfg.layout.substeps),
                                     "truth")
            self._status = SharedStatus.create()
            ctx = multiprocessing.get_context(cfg.start_method)
            self._proc = ctx.Process(target=truth_writer_main,
                                     args=(cfg, self._ring.name, self._status.name),
                                     name="plant-sim-truth-writer", daemon=True)
            self._proc.start()
        except BaseException:
            self._release()
            raise
        self.sink = TruthRingSink(self._ring, cfg.layout.substeps)
        deadline = time.monotonic() + cfg.start_timeout_s
        while self._status.get("phase") == RecorderPhase.STARTING:
            if not self._proc.is_alive() or time.monotonic() > deadline:
                break
            time.sleep(0.005)
        if self._status.get("phase") != RecorderPhase.RUNNING:
            stats = self.stop(timeout_s=1.0)
            why = stats.error_text or (f"exit code {stats.exitcode}" if stats.exitcode
                                       is not None else "no answer")
            raise TruthWriterError(f"truth writer did not start: {why}")

    @property
    def ring(self) -> Ring:
        """The period ring (diagnostics: written, dropped, fill)."""
        return self._ring

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def check(self) -> str:
        """'' while the writer runs without errors, else what went wrong (a waitpid:
        poll at ~10 Hz, not every cycle)."""
        if self._final is not None:
            return self._final.error_text
        st = self._status
        if st.get("phase") == RecorderPhase.FAILED:
            return f"truth writer failed: {st.error_text()}"
        if not self._proc.is_alive():
            return (f"truth writer process died (exit code {self._proc.exitcode}); "
                    f"{self.path} has no summary, periods after its last chunk are lost")
        if st.get("error_count"):
            return f"truth writer: {st.error_text()}"
        age_s = st.heartbeat_age_ns() * 1e-9
        if st.get("phase") == RecorderPhase.RUNNING and age_s > self.config.heartbeat_timeout_s:
            return (f"truth writer hung: no pass for {age_s:.1f} s (process {self._proc.pid} "
                    f"alive); periods pile up in the ring and are dropped once it is full")
        return ""

    def stats(self) -> TruthWriterStats:
        """Current counters (the final ones after `stop`)."""
        if self._final is not None:
            return self._final
        out = TruthWriterStats(path=str(self.path))
        if self._ring is not None:
            out.periods_pushed = self._ring.written + self._ring.dropped
            out.periods_dropped = self._ring.dropped
            out.periods_unread = self._ring.fill()
        if self._status is not None:
            s = self._status.snapshot()
            out.periods_written = s["cycles_written"]
            out.periods_discarded = s["cycles_discarded"]
            out.records_written = s["cycles_written"] * self.config.layout.substeps
            out.chunks = s["flushes"]
            out.max_chunk_write_ms = s["max_flush_ns"] * 1e-6
            out.bytes_written = s["bytes_written"]
            out.error_count = s["error_count"]
            out.last_errno = s["last_errno"]
            out.error_text = s["error_text"]
            out.phase = RecorderPhase(s["phase"]).name
            if (self._proc is not None and self._proc.exitcode not in (None, 0)
                    and out.phase != RecorderPhase.FAILED.name):
                out.phase = RecorderPhase.FAILED.name
                out.error_text = out.error_text or (f"truth writer process died (exit code "
                                                    f"{self._proc.exitcode})")
        if self._proc is not None:
            out.exitcode = self._proc.exitcode
        return out

    def stop(self, timeout_s: float = 10.0) -> TruthWriterStats:
        """Ask the writer to drain and finish; escalate to SIGTERM, then SIGKILL. Releases
        the shared memory. Idempotent."""
        if self._final is not None:
            return self._final
        if self._proc is not None:
            stop_child(self._proc, self._status, timeout_s)
        self._final = self.stats()
        self._release()
        return self._final

    def _release(self) -> None:
        self.sink = None
        for block in (self._ring, self._status):
            if block is not None:
                block.close()
                block.unlink()

    def __enter__(self) -> TruthWriter:
        self.start()
        return self

    def __exit__(self, *exc_info) -> None:
        self.stop()


# ----------------------------------------------------------------- writer process
class _FileSink:
    """TruthLog plus the error policy: after the first OSError, discard and count."""

    def __init__(self, log: TruthLog, status: SharedStatus) -> None:
        self.log: TruthLog | None = log
        self.status = status

    def _fail(self, exc: OSError, what: str) -> None:
        self.status.record_error(f"{what} {self.log.path}: {exc.strerror or exc}",
                                 exc.errno or 0)
        self.log = None

    def write(self, periods: np.ndarray) -> None:
        if self.log is not None:
            t = time.monotonic_ns()
            try:
                self.log.write_periods(periods)
            except OSError as exc:
                self._fail(exc, "write")
            else:
                cost = time.monotonic_ns() - t
                st = self.status
                st.add("cycles_written", periods.size)
                st.add("flushes", 1)
                if cost > st.get("max_flush_ns"):
                    st.set("max_flush_ns", cost)
                st.set("bytes_written", self.log.bytes_written)
                return
        self.status.add("cycles_discarded", periods.size)

    def close(self) -> None:
        if self.log is None:
            return
        try:
            self.log.close()
            self.status.set("bytes_written", self.log.bytes_written)
        except OSError as exc:
            self._fail(exc, "finish")
        self.log = None


def run_truth_writer(config: TruthWriterConfig, ring: Ring, status: SharedStatus,
                     stop_fn) -> None:
    """Writer main loop until `stop_fn()` or ``stop_requested``, then drain and finish."""
    try:
        log = TruthLog(config.path, config.layout, config_toml=config.config_toml,
                       session=config.session, batch_periods=1 << 62)
    except OSError as exc:
        status.record_error(f"cannot create {config.path}: {exc.strerror or exc}",
                            exc.errno or 0)
        status.set("phase", RecorderPhase.FAILED)
        return
    sink = _FileSink(log, status)
    status.set("files_written", 1)
    status.set("phase", RecorderPhase.RUNNING)
    blocks: list[np.ndarray] = []
    held = 0
    last_write = time.monotonic()
    while True:
        stopping = stop_fn() or status.get("stop_requested") != 0
        batch = ring.pop_batch(config.max_chunk_periods - held)
        if batch.size:
            blocks.append(batch)
            held += batch.size
        now = time.monotonic()
        if held and (held >= config.max_chunk_periods or stopping
                     or now - last_write >= config.flush_period_s):
            sink.write(blocks[0] if len(blocks) == 1 else np.concatenate(blocks))
            blocks, held, last_write = [], 0, now
        status.beat()
        if stopping and held == 0 and ring.fill() == 0:
            break
        if not stopping and ring.fill() < config.max_chunk_periods:
            time.sleep(config.poll_period_s)
    sink.close()
    status.set("phase", RecorderPhase.FINISHED)


def truth_writer_main(config: TruthWriterConfig, ring_name: str, status_name: str) -> None:
    """Entry point of the writer process (attaches to the blocks created by the parent)."""
    terminated: list[float] = []
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: terminated.append(time.monotonic()))
    parent_pid = os.getppid()
    status = SharedStatus.attach(status_name)
    status.set("pid", os.getpid())
    ring = None

    def stop_fn() -> bool:
        late = bool(terminated) and time.monotonic() - terminated[0] > config.sigterm_grace_s
        return late or os.getppid() != parent_pid

    try:
        ring = Ring.attach(ring_name, period_dtype(config.layout.substeps))
        run_truth_writer(config, ring, status, stop_fn)
    except BaseException as exc:
        status.record_error(f"truth writer crashed: {type(exc).__name__}: {exc}")
        status.set("phase", RecorderPhase.FAILED)
        raise
    finally:
        if ring is not None:
            ring.close()
        status.close()
