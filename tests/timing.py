"""Wall-clock expectations of the `realtime` tests, and the one failure they may retry.

A realtime test runs processes against each other on a shared 2-core VM, where a busy loop
loses the CPU for > 1 ms about 40 times in 10 s. A bound on elapsed time (a signal handled
within 0.25 s, a log that ends within one flush window of a kill) can miss there without
anything being wrong, so such a bound raises `TimingMiss`, and only `TimingMiss` is retried
(`tests/conftest.py` gives every `realtime` test `RERUN`). A traceback, a non-zero exit, an
unfinished log or a wrong outcome is a plain AssertionError and fails at once.
"""

from __future__ import annotations

import pytest


class TimingMiss(AssertionError):
    """A wall-clock bound missed on a shared machine (the only retried failure)."""


#: The marker every `realtime` test carries: two reruns, for a timing miss only.
RERUN = pytest.mark.flaky(reruns=2, reruns_delay=1, only_rerun=[TimingMiss])


def within(value: float, limit: float, what: str) -> None:
    """Raise TimingMiss unless `value <= limit` (both in the unit `what` names)."""
    if not value <= limit:
        raise TimingMiss(f"{what}: {value:.6g} > {limit:.6g}")


def timing(condition: bool, what: str) -> None:
    """Raise TimingMiss unless `condition` (a wall-clock expectation held)."""
    if not condition:
        raise TimingMiss(what)
