"""Fixtures the angle path's tests share: the default part played by angle, 0.3 s long (its
orbit schedule is designed once per module; tests/conftest.py memoizes designs across them).
A module that needs another part defines its own `cfg` and `sched`, which take precedence."""

from __future__ import annotations

import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule


@pytest.fixture(scope="module")
def cfg():
    return load_config(sets=["reference.duration_s=0.3"])


@pytest.fixture(scope="module")
def sched(cfg):
    return design_schedule(cfg)
