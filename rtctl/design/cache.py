"""The schedule cache shared by `rtctl sim`, `rtctl sweep` and the baselines.

A schedule depends only on the model sections of the configuration (`rtctl.config.model_hash`),
its kind and, for a polar part, the profile file's numbers (the configuration names only its
path), so it is cached under `<kind>-<model hash>.schedule` (polar: the hash of the model hash
and the profile's content hash; the file is read and checked first, ProfileError). A cached
file is used only if it loads (version, shapes, content hash) and was designed by this
revision of the numerics (`rtctl.design.pipeline.is_current`); otherwise it is designed again
and replaced.

Publishing is safe between processes: the design is written to a name unique to the process
and moved over the cache name with `os.replace` (atomic on POSIX), so a reader sees the old
file, the new one or none — never a partial one — and two workers that design the same
schedule at once both succeed.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from rtctl.config import Config, model_hash
from rtctl.config.profile_file import check_profile
from rtctl.design.pipeline import design_schedule, is_current
from rtctl.design.schedule import Schedule, ScheduleError, load_schedule, save_schedule


def cache_path(cfg: Config, kind: str, cache_dir: Path) -> Path:
    """The cache file of (kind, model hash[, polar profile's content])."""
    key = model_hash(cfg)
    if cfg.reference.kind == "polar":
        key = hashlib.sha256(f"{key}|{check_profile(cfg).content_hash()}".encode()).hexdigest()
    return Path(cache_dir) / f"{kind}-{key[:24]}.schedule"


def cached_schedule(cfg: Config, kind: str, cache_dir: Path,
                    progress: Callable | None = None) -> tuple[Schedule, bool]:
    """(schedule, was_cached): the valid, current cached design, or a new one published."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_path(cfg, kind, cache_dir)
    if path.exists():
        try:
            sched = load_schedule(path)
        except ScheduleError:
            sched = None            # damaged: redesign and replace it below
        if sched is not None and is_current(sched):
            return sched, True
    sched = design_schedule(cfg, kind, progress=progress)
    fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=f".{path.name}.", suffix=".part")
    os.close(fd)
    try:
        save_schedule(sched, tmp)   # itself temp-then-rename onto our unique name
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return sched, False
