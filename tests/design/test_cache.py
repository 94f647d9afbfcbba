"""The schedule cache: a cached design of an older numerics revision is designed again."""

from __future__ import annotations

from rtctl.config import load_config
from rtctl.design.cache import cache_path, cached_schedule
from rtctl.design.pipeline import DESIGN_REVISION, is_current
from rtctl.design.schedule import Schedule, load_schedule, save_schedule

SHORT = ["reference.duration_s=0.06", "reference.ramp_s=0.01"]


def test_a_stale_design_revision_is_redesigned_and_replaced(tmp_path):
    cfg = load_config(sets=SHORT)
    sched, cached = cached_schedule(cfg, "nonlinear", tmp_path)
    assert not cached and is_current(sched)
    again, cached = cached_schedule(cfg, "nonlinear", tmp_path)
    assert cached and again.content_hash == sched.content_hash

    path = cache_path(cfg, "nonlinear", tmp_path)
    old = Schedule(dict(sched.arrays), dict(sched.meta, design_revision=DESIGN_REVISION - 1))
    save_schedule(old, path)
    assert not is_current(load_schedule(path))
    fresh, cached = cached_schedule(cfg, "nonlinear", tmp_path)
    assert not cached and is_current(fresh)
    assert is_current(load_schedule(path))            # the stale file was replaced
