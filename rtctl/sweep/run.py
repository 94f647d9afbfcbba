"""A robustness sweep end to end: validate, draw, share the schedule, run samples, summarize.

`run_sweep(spec, engine, progress)` is the library entry point of `rtctl sweep`. It validates
every drawn configuration before running any (ConfigError), designs the schedule once in this
process when all samples share one model (the usual case: only `plant_sim.*` varies) so the
workers only read it, maps `rtctl.sweep.worker.run_sample` over the engine, and returns the
result dict (samples ordered by index, summary, figure path), also written as `sweep.json`
beside the sample sessions.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rtctl.config import load_config, model_hash
from rtctl.design.cache import cached_schedule
from rtctl.sim.run import SCHEDULE_KIND, new_log_dir
from rtctl.sweep.engine import Engine
from rtctl.sweep.plot import sweep_figure
from rtctl.sweep.spec import VaryRange, draw, resolve_ranges, sample_sets, validate_samples
from rtctl.sweep.stats import summarize
from rtctl.sweep.worker import SampleTask, run_sample


@dataclass(frozen=True)
class SweepSpec:
    """What to sweep: base configuration, ranges, sample count, controller, seed, output."""
    config_path: str | None
    sets: tuple
    ranges: tuple                 # VaryRange, as parsed (resolved by run_sweep)
    samples: int
    controller: str = "nonlinear-lqg"
    seed: int = 0
    log_root: str = "logs"
    plot_path: str | None = None
    extra: dict = field(default_factory=dict)


def prepare(spec: SweepSpec) -> tuple[list[VaryRange], list[dict]]:
    """Resolve the ranges, draw the samples and validate every drawn configuration."""
    ranges = resolve_ranges(spec.config_path, spec.sets, list(spec.ranges))
    draws = draw(ranges, spec.samples, spec.seed)
    validate_samples(spec.config_path, spec.sets, ranges, draws)
    return ranges, draws


def _tasks(spec: SweepSpec, ranges, draws, sweep_dir: Path, cache: Path) -> list[SampleTask]:
    kind = SCHEDULE_KIND[spec.controller]
    return [SampleTask(i, spec.config_path, tuple(spec.sets),
                       tuple(sample_sets(ranges, p)), p, spec.controller, kind,
                       str(sweep_dir), str(cache)) for i, p in enumerate(draws)]


def _prewarm(tasks: list[SampleTask]) -> int:
    """Design the one shared schedule here if every sample has the same model; returns the
    number of distinct models (refused design → DesignError)."""
    hashes = {}
    for t in tasks:
        cfg = load_config(t.config_path, [*t.sets, *t.sample_sets])
        hashes.setdefault(model_hash(cfg), cfg)
    if len(hashes) == 1 and tasks:
        cached_schedule(next(iter(hashes.values())), tasks[0].kind, Path(tasks[0].cache_dir))
    return len(hashes)


def _error_row(task: SampleTask, exc: BaseException) -> dict:
    return {"index": task.index, "params": dict(task.params), "status": "error",
            "reason": f"{type(exc).__name__}: {exc}"}


def run_sweep(spec: SweepSpec, engine: Engine,
              progress: Callable[[int, int, dict], None] | None = None) -> dict:
    """Run the sweep on `engine`; progress(done, total, row) after each finished sample."""
    t0 = time.perf_counter()
    ranges, draws = prepare(spec)
    root = Path(spec.log_root)
    sweep_dir = new_log_dir(root, "sweep")
    sweep_dir.mkdir(parents=True)
    tasks = _tasks(spec, ranges, draws, sweep_dir, root / ".cache")
    models = _prewarm(tasks)
    rows: list[dict | None] = [None] * len(tasks)
    for done, (i, outcome) in enumerate(engine.map_unordered(run_sample, tasks), start=1):
        row = _error_row(tasks[i], outcome) if isinstance(outcome, BaseException) else outcome
        rows[i] = row
        if progress is not None:
            progress(done, len(tasks), row)
    plot = Path(spec.plot_path) if spec.plot_path else sweep_dir / "sweep.png"
    result = {
        "controller": spec.controller, "engine": engine.name, "seed": spec.seed,
        "samples": len(tasks), "config": spec.config_path, "sets": list(spec.sets),
        "vary": [{"key": r.key, "lo": r.lo, "hi": r.hi, "integer": r.integer,
                  "nominal": r.nominal} for r in ranges],
        "distinct_models": models, "log_dir": str(sweep_dir),
        "rows": rows, "summary": summarize(rows, ranges), **spec.extra,
    }
    title = f"rtctl sweep — {spec.controller}, {len(tasks)} samples (seed {spec.seed})"
    result["plot"] = str(sweep_figure(plot, rows, ranges, title))
    result["wall_s"] = time.perf_counter() - t0
    (sweep_dir / "sweep.json").write_text(json.dumps(result, indent=2, sort_keys=True))
    return result
