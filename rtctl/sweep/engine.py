"""Where sweep samples run: one small interface, a local process pool or a Dask cluster.

An engine maps a top-level function over picklable tasks and yields `(position, outcome)` as
each finishes, in completion order; `outcome` is the function's return value or the exception
it raised. Engines are context managers (they own their workers).

- `local`: `concurrent.futures.ProcessPoolExecutor` with a forkserver context (spawn where
  forkserver is missing) — no fork of a parent that holds threads or buses. Its workers are not
  daemonic, so each session can start its recorder process.
- `dask`: `dask.distributed.Client` — the scheduler at `address`, or a `LocalCluster` of
  `workers` single-threaded worker processes bound to 127.0.0.1 with no dashboard (the
  scheduler's plain HTTP routes listen on 127.0.0.1 as well). Dask is an
  optional dependency; without it `make_engine("dask")` raises EngineUnavailable saying how to
  install it. Dask's worker processes are daemonic by default, which forbids the recorder
  process each session starts, so the local cluster is created with
  `distributed.worker.daemon = False`; workers of a remote cluster need the same setting and
  must see the same file system for the log folder and schedule cache.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Protocol

ENGINES = ("local", "dask")


class EngineUnavailable(RuntimeError):
    """The chosen engine cannot run here (missing package, unreachable scheduler)."""


class Engine(Protocol):
    name: str

    def map_unordered(self, fn: Callable, tasks: list) -> Iterator[tuple[int, object]]:
        """Yield (position in tasks, result or exception) as each task finishes."""
        ...

    def __enter__(self) -> Engine: ...

    def __exit__(self, *exc) -> None: ...


class LocalEngine:
    """A process pool on this machine."""

    name = "local"

    def __init__(self, workers: int) -> None:
        methods = multiprocessing.get_all_start_methods()
        ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
        self.workers = max(1, int(workers))
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)

    def map_unordered(self, fn: Callable, tasks: list) -> Iterator[tuple[int, object]]:
        futures = {self._pool.submit(fn, t): i for i, t in enumerate(tasks)}
        for fut in as_completed(futures):
            exc = fut.exception()
            yield futures[fut], (exc if exc is not None else fut.result())

    def __enter__(self) -> LocalEngine:
        return self

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskEngine:
    """dask.distributed: an existing scheduler, or a loopback LocalCluster."""

    name = "dask"

    def __init__(self, workers: int, address: str | None = None) -> None:
        try:
            import dask
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise EngineUnavailable("--engine dask needs dask.distributed, which is not "
                                    "installed: pip install 'dask[distributed]' (or use "
                                    "--engine local)") from None
        self._cluster = None
        try:
            if address:
                self._client = Client(address, timeout="10s")
            else:
                with dask.config.set({"distributed.worker.daemon": False}):
                    self._cluster = LocalCluster(n_workers=max(1, int(workers)),
                                                 threads_per_worker=1, processes=True,
                                                 host="127.0.0.1", dashboard_address=None)
                self._client = Client(self._cluster)
        except OSError as e:
            self.close()
            raise EngineUnavailable(f"--engine dask: cannot reach the scheduler "
                                    f"{address or '(local cluster)'}: {e}") from None

    def addresses(self) -> dict:
        """Where the cluster listens: {"scheduler": URL, "workers": [URL...], "http": URL or
        None}. A local cluster binds 127.0.0.1 only; its scheduler's HTTP server (health and
        metrics routes; the Bokeh dashboard is off) listens on 127.0.0.1 too."""
        info = self._client.scheduler_info()
        http = self._cluster.dashboard_link if self._cluster is not None else None
        return {"scheduler": self._client.scheduler.address,
                "workers": sorted(info.get("workers", {})),
                "http": http if info.get("services", {}).get("dashboard") else None}

    def map_unordered(self, fn: Callable, tasks: list) -> Iterator[tuple[int, object]]:
        from dask.distributed import as_completed as dask_completed

        futures = self._client.map(fn, tasks, pure=False)
        where = {f.key: i for i, f in enumerate(futures)}
        for fut in dask_completed(futures):
            exc = fut.exception()
            yield where[fut.key], (exc if exc is not None else fut.result())

    def close(self) -> None:
        client = getattr(self, "_client", None)
        if client is not None:
            client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __enter__(self) -> DaskEngine:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_engine(name: str, workers: int, address: str | None = None) -> Engine:
    """The engine called `name` (local | dask); raises EngineUnavailable or ValueError."""
    if name == "local":
        if address:
            raise ValueError("--address is for --engine dask only")
        return LocalEngine(workers)
    if name == "dask":
        return DaskEngine(workers, address)
    raise ValueError(f"unknown engine {name!r}; use one of {', '.join(ENGINES)}")
