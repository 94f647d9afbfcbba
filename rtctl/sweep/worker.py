"""One sweep sample in a worker process: configuration → shared schedule → lockstep session.

`run_sample(task)` is a top-level function of plain, picklable inputs so that any engine
(a local process pool or a Dask cluster) can ship it. It returns a small JSON-ready dict; a
design the pipeline refuses is a result (status "refused" with the reason), not an exception.

The schedule depends only on the model sections (`rtctl.config.model_hash`), not on
`plant_sim.*`, so samples that vary only the emulator share one schedule file in the cache.
`shared_schedule` makes that safe between processes: it reads the cache file if it is valid,
otherwise designs and publishes with a write to a name unique to the process followed by
`os.replace` (atomic on POSIX), so a reader sees the old file, the new one or none — never a
partial one — and two workers that design the same schedule at once both succeed.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from rtctl.config import Config, load_config, model_hash
from rtctl.design.nonlinear import DesignError
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import Schedule, ScheduleError, load_schedule, save_schedule


@dataclass(frozen=True)
class SampleTask:
    """Everything a worker needs for one sample (plain values only)."""
    index: int
    config_path: str | None
    sets: tuple            # base --set overrides
    sample_sets: tuple     # the drawn values as --set overrides
    params: dict           # the drawn values {key: value}
    controller: str
    kind: str              # schedule kind (nonlinear | linear)
    log_root: str
    cache_dir: str


def cache_path(cfg: Config, kind: str, cache_dir: Path) -> Path:
    """The cache file of (kind, model hash); the same naming as `rtctl sim`'s cache."""
    return Path(cache_dir) / f"{kind}-{model_hash(cfg)[:24]}.schedule"


def shared_schedule(cfg: Config, kind: str, cache_dir: Path) -> tuple[Schedule, bool]:
    """(schedule, was_cached): read the cached design or design and publish it atomically."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_path(cfg, kind, cache_dir)
    if path.exists():
        try:
            return load_schedule(path), True
        except ScheduleError:
            pass                    # damaged: redesign and replace it below
    sched = design_schedule(cfg, kind)
    fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=f".{path.name}.", suffix=".part")
    os.close(fd)
    try:
        save_schedule(sched, tmp)   # itself temp-then-rename onto our unique name
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return sched, False


def run_sample(task: SampleTask) -> dict:
    """Run one sample; returns index, params, status and the session's tracking numbers."""
    from rtctl.sim.run import simulate

    cfg = load_config(task.config_path, [*task.sets, *task.sample_sets])
    out = {"index": task.index, "params": dict(task.params)}
    try:
        sched, _ = shared_schedule(cfg, task.kind, Path(task.cache_dir))
    except DesignError as e:
        return {**out, "status": "refused", "reason": str(e)}
    rep = simulate(cfg, task.controller, Path(task.log_root), schedule=sched,
                   label=f"sweep-{task.index:04d}")
    return {**out, "status": "ran", "truth_rms_error_m": rep["truth_rms_error_m"],
            "truth_max_error_m": rep["truth_max_error_m"],
            "peak_current_A": rep["peak_current_A"], "final_state": rep["final_state"],
            "faults": rep.get("faults", []), "limit_violations": rep.get("limit_violations"),
            "wall_s": rep.get("wall_s"), "log_dir": rep["log_dir"],
            "schedule_hash": rep["schedule_hash"]}
