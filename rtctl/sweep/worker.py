"""One sweep sample in a worker process: configuration → shared schedule → lockstep session.

`run_sample(task)` is a top-level function of plain, picklable inputs so that any engine
(a local process pool or a Dask cluster) can ship it. It returns a small JSON-ready dict; a
design the pipeline refuses is a result (status "refused" with the reason), not an exception.

The schedule depends only on the model sections (`rtctl.config.model_hash`), not on
`plant_sim.*`, so samples that vary only the emulator share one schedule file in the cache.
`rtctl.design.cache.cached_schedule` makes that safe between processes (atomic publish).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rtctl.config import load_config
from rtctl.design.cache import cached_schedule
from rtctl.design.nonlinear import DesignError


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


def run_sample(task: SampleTask) -> dict:
    """Run one sample; returns index, params, status and the session's tracking numbers."""
    from rtctl.sim.run import simulate

    cfg = load_config(task.config_path, [*task.sets, *task.sample_sets])
    out = {"index": task.index, "params": dict(task.params)}
    try:
        sched, _ = cached_schedule(cfg, task.kind, Path(task.cache_dir))
    except DesignError as e:
        return {**out, "status": "refused", "reason": str(e)}
    rep = simulate(cfg, task.controller, Path(task.log_root), schedule=sched,
                   label=f"sweep-{task.index:04d}")
    return {**out, "status": "ran", "truth_rms_error_m": rep["truth_rms_error_m"],
            "truth_max_error_m": rep["truth_max_error_m"],
            "predicted_rms_error_m": (rep.get("intersample_check") or {}).get("tip_rms_m"),
            "peak_current_A": rep["peak_current_A"], "final_state": rep["final_state"],
            "faults": rep.get("faults", []), "limit_violations": rep.get("limit_violations"),
            "wall_s": rep.get("wall_s"), "log_dir": rep["log_dir"],
            "schedule_hash": rep["schedule_hash"]}
